# gaussians + renders + masks -> features.h5 (SAGA's scale-aware contrastive affinity features).


rule distill:
    input:
        gaussians=lambda w: gaussians_ply(w.ds, w.sc, w.p),
        renders=lambda w: part_path(w.ds, "render", w.sc, w.p, "renders.h5"),
        masks=lambda w: part_path(w.ds, "segment", w.sc, w.p, "masks.h5"),
    output:
        features="results/{ds}/{sc}/{p}/features.h5",
    params:
        cfg=lambda w: stage_json(w.ds, "distill"),
        code=code("distill"),
    log:
        log_path("distill", per_part=True),
    benchmark:
        bench_path("distill", per_part=True)
    priority: PRIORITY["distill"]
    threads: THREADS["distill"]
    resources:
        mem_mb=memory_mb("distill"),
        runtime=RUNTIME["distill"],
        gpu=lambda w: gpu_resource(w.ds, "distill"),
    shell:
        "{PY}.distill --gaussians {input.gaussians} --renders {input.renders} --masks {input.masks}"
        " --features {output.features} --config {params.cfg:q} --threads {threads} --log {log}"
