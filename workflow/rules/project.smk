# points.h5 -> parts.h5 per room -> partitions.done per dataset (the checkpoint: how many parts a room has is known
#                                    only once its points are read)
#           -> {p}/views.h5 per part: the paper's multi-view projection with occlusion.
#
# One checkpoint for the dataset, not one per room: Snakemake re-evaluates its whole DAG each time a checkpoint
# finishes, so a checkpoint per room cost the scheduler O(rooms) per job and O(rooms^2) in all (snakemake issues
# 292, 3003, 3981; measured: docs/PERFORMANCE.md, Scale). The rooms' partition jobs are ordinary jobs; `partitions`
# waits for all of them and is the one re-evaluation. So every room's ingest and partition run before the first
# projection; a room's parts.h5 does not depend on that order.


def partition_config(w):
    # A 3D-GS scene trained elsewhere brings its own frame: it is one part, nothing to cut.
    if external_gaussians(w.ds, w.sc):
        return stage_json(w.ds, "partition", mode="none")
    return stage_json(w.ds, "partition")


rule partition:
    input:
        points=lambda w: scene_path(w.ds, "ingest", w.sc, "points.h5"),
    output:
        parts="results/{ds}/{sc}/parts.h5",
    params:
        cfg=partition_config,
        code=code("partition"),
    log:
        log_path("partition"),
    benchmark:
        bench_path("partition")
    priority: PRIORITY["partition"]
    threads: THREADS["partition"]
    resources:
        mem_mb=memory_mb("partition"),
        runtime=RUNTIME["partition"],
    shell:
        "{PY}.partition --points {input.points} --parts {output.parts} --config {params.cfg:q} --log {log}"


checkpoint partitions:
    input:
        parts=lambda w: [scene_path(w.ds, "partition", sc, "parts.h5") for sc in scenes(w.ds)],
    output:
        done="results/{ds}/partitions.done",
    localrule: True
    priority: PRIORITY["partitions"]
    threads: THREADS["partitions"]
    shell:
        "touch {output.done}"


rule project:
    input:
        points=lambda w: scene_path(w.ds, "ingest", w.sc, "points.h5"),
        parts=lambda w: scene_path(w.ds, "partition", w.sc, "parts.h5"),
    output:
        views="results/{ds}/{sc}/{p}/views.h5",
        sheet=report(
            "results/{ds}/{sc}/{p}/views.png",
            category="Views",
            subcategory="{ds}",
            caption="../report/views.rst",
            labels={"dataset": "{ds}", "scene": "{sc}", "part": "{p}", "figure": "projected views"},
        ),
    params:
        cfg=lambda w: stage_json(w.ds, "project"),
        code=code("project"),
    log:
        log_path("project", per_part=True),
    benchmark:
        bench_path("project", per_part=True)
    priority: PRIORITY["project"]
    threads: THREADS["project"]
    resources:
        mem_mb=memory_mb("project"),
        runtime=RUNTIME["project"],
    shell:
        "{PY}.project --points {input.points} --parts {input.parts} --part {wildcards.p} --views {output.views}"
        " --contact-sheet {output.sheet} --config {params.cfg:q} --threads {threads} --log {log}"
