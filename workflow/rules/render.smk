# gaussians_fit.ply (or a 3D-GS scene trained elsewhere) + views.h5 -> renders.h5 (dense, occlusion-aware) +
# gaussians.ply (those the renders show: the multi-view consistency check runs on render's pass over every view,
# so a variant without it reuses the fit).


def render_inputs(w):
    inputs = {"gaussians": fitted_gaussians_ply(w.ds, w.sc, w.p)}
    if not external_gaussians(w.ds, w.sc):
        inputs["views"] = part_path(w.ds, "project", w.sc, w.p, "views.h5")
    return inputs


def render_args(w, input):
    return f"--views {input.views}" if "views" in input.keys() else ""


rule render:
    input:
        unpack(render_inputs),
    output:
        renders="results/{ds}/{sc}/{p}/renders.h5",
        rendered_gaussians="results/{ds}/{sc}/{p}/gaussians.ply",
        sheet=report(
            "results/{ds}/{sc}/{p}/renders.png",
            category="Renders",
            subcategory="{ds}",
            caption="../report/renders.rst",
            labels={"dataset": "{ds}", "scene": "{sc}", "part": "{p}", "figure": "3D-GS renders"},
        ),
    params:
        # cameras for Gaussians trained elsewhere come from the project section's trajectory
        cfg=lambda w: stage_json(w.ds, "render", trajectory=stage_config(w.ds, "project")),
        views=render_args,
        code=code("render"),
    log:
        log_path("render", per_part=True),
    benchmark:
        bench_path("render", per_part=True)
    priority: PRIORITY["render"]
    threads: THREADS["render"]
    resources:
        mem_mb=memory_mb("render"),
        runtime=RUNTIME["render"],
        gpu=lambda w: gpu_resource(w.ds, "render"),
    shell:
        "{PY}.render --gaussians {input.gaussians} {params.views} --renders {output.renders}"
        " --contact-sheet {output.sheet} --rendered-gaussians {output.rendered_gaussians}"
        " --config {params.cfg:q} --threads {threads} --log {log}"
