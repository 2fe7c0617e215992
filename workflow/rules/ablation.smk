# The paper's ablation (Table 6): config/ablation.yaml lists the rows, each a variant (common.smk) of the dataset.
#   snakemake -j2 results/tiny/ablation.tsv
# Needs sweep.smk (the `sweeps` module; the table is written by pointgs_stages.report.sweep).
#
# The projection-only row has no 3D-GS: views.h5 -> view_masks.h5 (the segment stage on the projected point images)
# -> projection_labels.h5 (pointgs_stages.ablation.project_labels: labels through the visible-point index, merged across views
# by the vote stage's rule) -> results/{ds}/projection/classes.h5 (group) -> results/{ds}/projection/miou.json.
# Its artifacts live in the canonical directory of that chain: only overrides of its own stages count.

ABLATION_SCHEMA = yaml.safe_load((SCHEMAS / "ablation.schema.yaml").read_text())
projection_dir = VARIANTS.projection_dir


def ablation_rows(ds):
    """(spec, rows) of config/ablation.yaml (pointgs_stages.pipeline.sweeps.ablation_rows): per row its label, the
    metrics file, and one value per override key."""
    spec, path = sweeps.load_spec("config/ablation.yaml", WORKFLOW_ROOT.parent, ABLATION_SCHEMA)
    return spec, sweeps.ablation_rows(VARIANTS, ds, spec, str(path))


rule ablation:
    input:
        metrics=lambda w: [row["metrics"] for row in ablation_rows(w.ds)[1]],
    output:
        table="results/{ds}/ablation.tsv",
        plot=report(
            "results/{ds}/ablation.png",
            category="Sweeps",
            subcategory="{ds}",
            caption="../report/sweep.rst",
            labels={"dataset": "{ds}", "sweep": "ablation"},
        ),
    params:
        cfg=lambda w: json.dumps(
            {
                "name": ablation_rows(w.ds)[0].get("name", "ablation"),
                "description": ablation_rows(w.ds)[0].get("description", ""),
                "rows": [{"label": r["label"], "values": r["values"]} for r in ablation_rows(w.ds)[1]],
            }
        ),
        code=code("report.sweep"),
    log:
        "logs/{ds}/ablation.log",
    benchmark:
        "benchmarks/{ds}/ablation.tsv"
    priority: PRIORITY["ablation"]
    threads: THREADS["ablation"]
    resources:
        mem_mb=memory_mb("ablation"),
        runtime=RUNTIME["ablation"],
    shell:
        "{PY}.report.sweep --metrics {input.metrics} --table {output.table} --plot {output.plot} --config {params.cfg:q} --log {log}"


# ---------------------------------------------------------------- the projection-only path


rule segment_views:
    input:
        views=lambda w: part_path(w.ds, "project", w.sc, w.p, "views.h5"),
    output:
        masks="results/{ds}/{sc}/{p}/view_masks.h5",
        sheet="results/{ds}/{sc}/{p}/view_masks.png",
    params:
        cfg=lambda w: stage_json(w.ds, "segment"),
        code=code("segment"),
    log:
        log_path("segment_views", per_part=True),
    benchmark:
        bench_path("segment_views", per_part=True)
    priority: PRIORITY["segment_views"]
    threads: THREADS["segment_views"]
    resources:
        mem_mb=memory_mb("segment_views"),
        runtime=RUNTIME["segment_views"],
    shell:
        "{PY}.segment --renders {input.views} --masks {output.masks} --contact-sheet {output.sheet}"
        " --config {params.cfg:q} --threads {threads} --log {log}"


def projection_label_inputs(w):
    names = parts(w.ds, w.sc)
    return {
        "points": scene_path(w.ds, "ingest", w.sc, "points.h5"),
        "views": [part_path(w.ds, "project", w.sc, p, "views.h5") for p in names],
        "masks": [f"{projection_dir(w.ds, 'segment')}/{w.sc}/{p}/view_masks.h5" for p in names],
    }


rule project_labels:
    input:
        unpack(projection_label_inputs),
    output:
        point_labels="results/{ds}/{sc}/projection_labels.h5",
    params:
        files=lambda w, input, output: cli_flags(input, ["points", "views", "masks"])
        + " "
        + cli_flags(output, ["point_labels"]),
        cfg=lambda w: stage_json(w.ds, "vote"),
        code=code("ablation.project_labels"),
    log:
        log_path("project_labels"),
    benchmark:
        bench_path("project_labels")
    priority: PRIORITY["project_labels"]
    threads: THREADS["project_labels"]
    resources:
        mem_mb=memory_mb("project_labels"),
        runtime=RUNTIME["project_labels"],
    # the part list comes from the partitions checkpoint: the flags are built by cli_flags (see common.smk)
    shell:
        "{PY}.ablation.project_labels {params.files} --config {params.cfg:q} --threads {threads} --log {log}"


rule group_projection:
    input:
        points=lambda w: [scene_path(w.ds, "ingest", sc, "points.h5") for sc in scenes(w.ds)],
        point_labels=lambda w: [f"{projection_dir(w.ds, 'vote')}/{sc}/projection_labels.h5" for sc in scenes(w.ds)],
    output:
        classes="results/{ds}/projection/classes.h5",
        model="results/{ds}/projection/group_model.h5",
    params:
        cfg=lambda w: stage_json(w.ds, "group"),
        code=code("group"),
    log:
        "logs/{ds}/group_projection.log",
    benchmark:
        "benchmarks/{ds}/group_projection.tsv"
    priority: PRIORITY["group_projection"]
    threads: THREADS["group_projection"]
    resources:
        mem_mb=memory_mb("group_projection"),
        runtime=RUNTIME["group_projection"],
    shell:
        "{PY}.group --points {input.points} --point-labels {input.point_labels} --classes {output.classes}"
        " --model {output.model}"
        " --config {params.cfg:q} --threads {threads} --log {log}"


rule evaluate_projection:
    input:
        classes=lambda w: f"{projection_dir(w.ds, 'group')}/projection/classes.h5",
        gt=gt_files,
    output:
        metrics="results/{ds}/projection/miou.json",
        per_scene="results/{ds}/projection/per_scene.json",
        confusion=report(
            "results/{ds}/projection/confusion.png",
            category="Metrics",
            subcategory="{ds}",
            caption="../report/confusion.rst",
            labels={"dataset": "{ds}", "method": "projection only (ablation)", "figure": "confusion matrix"},
        ),
    params:
        cfg=lambda w: stage_json(w.ds, "evaluate"),
        code=code("evaluate"),
    log:
        "logs/{ds}/evaluate_projection.log",
    benchmark:
        "benchmarks/{ds}/evaluate_projection.tsv"
    priority: PRIORITY["evaluate_projection"]
    threads: THREADS["evaluate_projection"]
    resources:
        mem_mb=memory_mb("evaluate_projection"),
        runtime=RUNTIME["evaluate_projection"],
    shell:
        EVALUATE_SHELL
