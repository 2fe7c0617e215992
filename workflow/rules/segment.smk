# renders.h5 -> masks.h5: multi-granularity 2D masks with a 3D scale each (graph-based by default, SAM optional).


rule segment:
    input:
        renders=lambda w: part_path(w.ds, "render", w.sc, w.p, "renders.h5"),
    output:
        masks="results/{ds}/{sc}/{p}/masks.h5",
        sheet=report(
            "results/{ds}/{sc}/{p}/masks.png",
            category="Masks",
            subcategory="{ds}",
            caption="../report/masks.rst",
            labels={"dataset": "{ds}", "scene": "{sc}", "part": "{p}", "figure": "2D masks"},
        ),
    params:
        cfg=lambda w: stage_json(w.ds, "segment"),
        code=code("segment"),
    log:
        log_path("segment", per_part=True),
    benchmark:
        bench_path("segment", per_part=True)
    priority: PRIORITY["segment"]
    threads: THREADS["segment"]
    resources:
        mem_mb=memory_mb("segment"),
        runtime=RUNTIME["segment"],
    shell:
        "{PY}.segment --renders {input.renders} --masks {output.masks} --contact-sheet {output.sheet}"
        " --config {params.cfg:q} --threads {threads} --log {log}"


rule mask_diagnostics:
    # For the report only: mask purity against ground truth. No method stage reads its output.
    input:
        masks=lambda w: part_path(w.ds, "segment", w.sc, w.p, "masks.h5"),
        views=lambda w: part_path(w.ds, "project", w.sc, w.p, "views.h5"),
        gt=lambda w: scene_path(w.ds, "ingest", w.sc, "gt.h5"),
    output:
        report="results/{ds}/{sc}/{p}/mask_diagnostics.json",
    params:
        code=code("report.mask_diagnostics"),
    log:
        log_path("mask_diagnostics", per_part=True),
    benchmark:
        bench_path("mask_diagnostics", per_part=True)
    priority: PRIORITY["mask_diagnostics"]
    threads: THREADS["mask_diagnostics"]
    resources:
        mem_mb=memory_mb("mask_diagnostics"),
        runtime=RUNTIME["mask_diagnostics"],
    shell:
        "{PY}.report.mask_diagnostics --masks {input.masks} --views {input.views} --gt {input.gt}"
        " --report {output.report} --log {log}"
