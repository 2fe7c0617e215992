# all parts' aligned centres + Gaussian labels + points -> point_labels.h5 + segmented.ply (+ labelled 3D-GS PLY).


def transfer_inputs(w):
    names = parts(w.ds, w.sc)
    return {
        "points": scene_path(w.ds, "ingest", w.sc, "points.h5"),
        "parts": scene_path(w.ds, "partition", w.sc, "parts.h5"),
        "aligned": [part_path(w.ds, "align", w.sc, p, "aligned.h5") for p in names],
        "labels": [part_path(w.ds, "cluster", w.sc, p, "gaussian_labels.h5") for p in names],
        "gaussians": [gaussians_ply(w.ds, w.sc, p) for p in names],
    }


rule transfer:
    input:
        unpack(transfer_inputs),
    output:
        point_labels="results/{ds}/{sc}/point_labels.h5",
        segmented="results/{ds}/{sc}/segmented.ply",
        labelled_gaussians="results/{ds}/{sc}/gaussians_labelled.ply",
    params:
        files=lambda w, input, output: cli_flags(input, ["points", "parts", "aligned", "labels", "gaussians"])
        + " "
        + cli_flags(output, ["point_labels", "segmented", "labelled_gaussians"]),
        cfg=lambda w: stage_json(w.ds, "transfer"),
        code=code("transfer"),
    log:
        log_path("transfer"),
    benchmark:
        bench_path("transfer")
    priority: PRIORITY["transfer"]
    threads: THREADS["transfer"]
    resources:
        mem_mb=memory_mb("transfer"),
        runtime=RUNTIME["transfer"],
    # the part list comes from the partitions checkpoint: the flags are built by cli_flags (see common.smk)
    shell:
        "{PY}.transfer {params.files} --config {params.cfg:q} --threads {threads} --log {log}"
