# views.h5 -> gaussians_fit.ply (the 3D-GS fit) + fit.json (held-out PSNR, counts).


rule fit:
    input:
        points=lambda w: scene_path(w.ds, "ingest", w.sc, "points.h5"),
        views=lambda w: part_path(w.ds, "project", w.sc, w.p, "views.h5"),
    output:
        gaussians="results/{ds}/{sc}/{p}/gaussians_fit.ply",
        metrics="results/{ds}/{sc}/{p}/fit.json",
    params:
        cfg=lambda w: stage_json(w.ds, "fit"),
        code=code("fit"),
    log:
        log_path("fit", per_part=True),
    benchmark:
        bench_path("fit", per_part=True)
    priority: PRIORITY["fit"]
    threads: THREADS["fit"]
    resources:
        mem_mb=memory_mb("fit"),
        runtime=RUNTIME["fit"],
        gpu=lambda w: gpu_resource(w.ds, "fit"),
    shell:
        "{PY}.fit --points {input.points} --views {input.views} --gaussians {output.gaussians}"
        " --metrics {output.metrics} --config {params.cfg:q} --threads {threads} --log {log}"
