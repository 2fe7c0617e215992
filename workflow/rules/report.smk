# Figures and tables for `snakemake --report`: pictures of the segmented clouds (PointGS and the baseline next to
# ground truth), a metrics page per dataset, the 3D viewer page per dataset, and a target that gathers every report
# item of a dataset:
#   snakemake -j2 results/demo/figures.done
#   snakemake -j2 results/demo/viewer.done          # results/demo/viewer/index.html alone
#   snakemake --report report.html results/demo/figures.done


FIGURE_METHODS = {"pointgs": "PointGS", "baseline": "geometric baseline"}


def figure_inputs(w):
    inputs = {
        "points": scene_path(w.ds, "ingest", w.sc, "points.h5"),
        "gt": scene_path(w.ds, "ingest", w.sc, "gt.h5"),
    }
    if w.method == "pointgs":
        inputs.update(classes=f"{stage_dir(w.ds, 'group')}/classes.h5", metrics=f"results/{w.ds}/miou.json")
    else:
        inputs.update(
            classes=f"{stage_dir(w.ds, 'baseline')}/baseline/classes.h5",
            metrics=f"results/{w.ds}/baseline/miou.json",
        )
    return inputs


rule figures_scene:
    input:
        unpack(figure_inputs),
    output:
        figure=report(
            "results/{ds}/figures/{method}/{sc}.png",
            category="Segmented clouds",
            subcategory="{ds}",
            caption="../report/figures.rst",
            labels={"dataset": "{ds}", "scene": "{sc}", "method": "{method}", "figure": "segmented cloud"},
        ),
    params:
        cfg=lambda w: json.dumps({**config.get("figures", {}), "method": FIGURE_METHODS[w.method]}, sort_keys=True),
        code=code("report.figures"),
    wildcard_constraints:
        method="pointgs|baseline",
    log:
        "logs/{ds}/figures/{method}/{sc}.log",
    benchmark:
        "benchmarks/{ds}/figures/{method}/{sc}.tsv"
    priority: PRIORITY["figures_scene"]
    threads: THREADS["figures_scene"]
    resources:
        mem_mb=memory_mb("figures_scene"),
        runtime=RUNTIME["figures_scene"],
    shell:
        "{PY}.report.figures --points {input.points} --gt {input.gt} --classes {input.classes} --metrics {input.metrics}"
        " --figure {output.figure} --config {params.cfg:q} --threads {threads} --log {log}"


def fit_metrics(w):
    """fit.json of every part fitted here (scenes with external 3D-GS have none)."""
    return [
        part_path(w.ds, "fit", sc, p, "fit.json")
        for sc in scenes(w.ds)
        if not external_gaussians(w.ds, sc)
        for p in parts(w.ds, sc)
    ]


rule metrics_table:
    input:
        metrics="results/{ds}/miou.json",
        baseline="results/{ds}/baseline/miou.json",
        fit=fit_metrics,
    output:
        table=report(
            "results/{ds}/metrics.html",
            category="Metrics",
            subcategory="{ds}",
            caption="../report/metrics_table.rst",
            labels={"dataset": "{ds}", "method": "PointGS and baseline", "figure": "metrics table"},
        ),
        summary="results/{ds}/metrics.tsv",
    params:
        cfg=lambda w: json.dumps({"dataset": w.ds}),
        fit_flags=lambda w, input: " ".join(f"--fit {shlex.quote(f)}" for f in input.fit),
        code=code("report.metrics_table"),
    log:
        "logs/{ds}/metrics_table.log",
    benchmark:
        "benchmarks/{ds}/metrics_table.tsv"
    priority: PRIORITY["metrics_table"]
    threads: THREADS["metrics_table"]
    resources:
        mem_mb=memory_mb("metrics_table"),
        runtime=RUNTIME["metrics_table"],
    shell:
        "{PY}.report.metrics_table --metrics {input.metrics} --baseline {input.baseline} {params.fit_flags}"
        " --table {output.table} --summary {output.summary} --config {params.cfg:q} --log {log}"


def viewer_inputs(w):
    """Every scene's points and labels, both methods' classes and scores, and the lockfile of the page's three.js."""
    return {
        "points": [scene_path(w.ds, "ingest", sc, "points.h5") for sc in scenes(w.ds)],
        "gt": gt_files(w),
        "classes": f"{stage_dir(w.ds, 'group')}/classes.h5",
        "metrics": f"results/{w.ds}/miou.json",
        "baseline_classes": f"{stage_dir(w.ds, 'baseline')}/baseline/classes.h5",
        "baseline_metrics": f"results/{w.ds}/baseline/miou.json",
        "three_lock": str(WORKFLOW_ROOT / "envs" / "viewer" / "package-lock.json"),
    }


rule viewer:
    input:
        unpack(viewer_inputs),
    output:
        page=report(
            "results/{ds}/viewer/index.html",
            category="3D viewer",
            subcategory="{ds}",
            caption="../report/viewer.rst",
            labels={"dataset": "{ds}", "method": "PointGS and baseline", "figure": "3D viewer"},
        ),
        done=touch("results/{ds}/viewer.done"),
    params:
        cfg=lambda w: json.dumps({**config.get("viewer", {}), "dataset": w.ds}, sort_keys=True),
        code=code("report.viewer"),
    log:
        "logs/{ds}/viewer.log",
    benchmark:
        "benchmarks/{ds}/viewer.tsv"
    priority: PRIORITY["viewer"]
    threads: THREADS["viewer"]
    resources:
        mem_mb=memory_mb("viewer"),
        runtime=RUNTIME["viewer"],
    shell:
        "{PY}.report.viewer --points {input.points} --gt {input.gt} --classes {input.classes}"
        " --metrics {input.metrics} --baseline-classes {input.baseline_classes}"
        " --baseline-metrics {input.baseline_metrics} --page {output.page} --config {params.cfg:q} --log {log}"


def report_items(w):
    """Every report item of dataset `ds`: figures, tables, confusion matrices, the 3D viewer and the per-part
    contact sheets."""
    items = [
        f"results/{w.ds}/metrics.html",
        f"results/{w.ds}/confusion.png",
        f"results/{w.ds}/baseline/confusion.png",
        f"results/{w.ds}/viewer.done",
    ]
    for sc in scenes(w.ds):
        items += [f"results/{w.ds}/figures/{method}/{sc}.png" for method in FIGURE_METHODS]
        for p in parts(w.ds, sc):
            if not external_gaussians(w.ds, sc):
                items.append(part_path(w.ds, "project", sc, p, "views.png"))
            items.append(part_path(w.ds, "render", sc, p, "renders.png"))
            items.append(part_path(w.ds, "segment", sc, p, "masks.png"))
    return items


rule figures:
    input:
        report_items,
    output:
        touch("results/{ds}/figures.done"),
    log:
        "logs/{ds}/figures.log",
    benchmark:
        "benchmarks/{ds}/figures.tsv"
    priority: PRIORITY["figures"]
    threads: THREADS["figures"]
    resources:
        mem_mb=memory_mb("figures"),
        runtime=RUNTIME["figures"],
    shell:
        "echo 'report items of {wildcards.ds}: {input}' > {log}"
