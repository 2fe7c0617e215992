# gaussians + points -> alignment.json + aligned.h5 (KDE denoising, diameter scale, ICP over 24 orientations). The
# alignment needs the Gaussians' centres only: it runs beside render/segment/distill/cluster, and a variant of those
# (a cluster seed, a scale gate) reuses it.


rule align:
    input:
        gaussians=lambda w: gaussians_ply(w.ds, w.sc, w.p),
        points=lambda w: scene_path(w.ds, "ingest", w.sc, "points.h5"),
        parts=lambda w: scene_path(w.ds, "partition", w.sc, "parts.h5"),
    output:
        alignment="results/{ds}/{sc}/{p}/alignment.json",
        aligned="results/{ds}/{sc}/{p}/aligned.h5",
    params:
        cfg=lambda w: stage_json(w.ds, "align"),
        code=code("align"),
    log:
        log_path("align", per_part=True),
    benchmark:
        bench_path("align", per_part=True)
    priority: PRIORITY["align"]
    threads: THREADS["align"]
    resources:
        mem_mb=memory_mb("align"),
        runtime=RUNTIME["align"],
    shell:
        "{PY}.align --gaussians {input.gaussians} --points {input.points} --parts {input.parts} --part {wildcards.p}"
        " --alignment {output.alignment} --aligned {output.aligned} --config {params.cfg:q}"
        " --threads {threads} --log {log}"
