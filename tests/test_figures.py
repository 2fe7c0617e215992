"""Tests of the figures and metrics_table stages on a tiny synthetic room."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pointgs_stages.report import figures, metrics_table, sweep
from pointgs_stages.errors import ConfigError, InputError
from pointgs_stages.io import write_h5

CLASS_NAMES = ["ceiling", "floor", "wall", "table"]


def synthetic_room(seed: int = 0):
    """A 4 x 3 x 2.5 m box room (floor, ceiling, two walls) with a table; labels per surface."""
    rng = np.random.default_rng(seed)
    parts, labels = [], []

    def add(points, label):
        parts.append(points)
        labels.append(np.full(len(points), label))

    n = 1500
    add(np.c_[rng.uniform(0, 4, n), rng.uniform(0, 3, n), np.zeros(n)], 1)
    add(np.c_[rng.uniform(0, 4, n), rng.uniform(0, 3, n), np.full(n, 2.5)], 0)
    add(np.c_[np.zeros(n), rng.uniform(0, 3, n), rng.uniform(0, 2.5, n)], 2)
    add(np.c_[rng.uniform(0, 4, n), np.full(n, 3.0), rng.uniform(0, 2.5, n)], 2)
    add(np.c_[rng.uniform(1.5, 2.5, 600), rng.uniform(1, 2, 600), np.full(600, 0.75)], 3)
    xyz = np.concatenate(parts).astype(np.float32)
    gt = np.concatenate(labels).astype(np.int32)
    gt[:50] = -1  # some unlabelled points
    rgb = (rng.uniform(0, 255, (len(xyz), 3))).astype(np.uint8)
    return xyz, rgb, gt


@pytest.fixture()
def scene(tmp_path):
    xyz, rgb, gt = synthetic_room()
    # predicted ids: a permutation of the classes plus one unmatched id (7) on the table's half
    pred = np.array([2, 0, 3, 1])[np.maximum(gt, 0)].astype(np.int32)
    pred[gt < 0] = 0  # unlabelled floor points predicted as floor
    pred[gt == 3] = np.where(np.arange((gt == 3).sum()) % 2 == 0, 1, 7)
    points = write_h5(tmp_path / "points.h5", "ingest", {"xyz": xyz, "rgb": rgb}, attrs={"scene": "room"})
    gt_path = write_h5(tmp_path / "gt.h5", "ingest_gt", {"labels": gt},
                       attrs={"scene": "room", "class_names": CLASS_NAMES, "has_labels": True})  # fmt: skip
    classes = write_h5(tmp_path / "classes.h5", "group", {"scenes/room/pred": pred, "scenes/room/segments": pred},
                       attrs={"scenes": ["room"], "num_classes": 4})  # fmt: skip
    metrics = tmp_path / "miou.json"
    metrics.write_text(json.dumps({"miou": 61.5, "matching": {"2": "ceiling", "0": "floor", "3": "wall",
                                                              "1": "table"}}))  # fmt: skip
    return {"points": points, "gt": gt_path, "classes": classes, "metrics": metrics}


def read_png(path):
    import matplotlib.image

    image = matplotlib.image.imread(str(path))
    return (image[..., :3] * 255).round().astype(np.uint8)


def test_sheet_size_panels_and_legend(scene, tmp_path):
    config = figures.FiguresConfig(panel_width=120, panel_height=90)
    out = tmp_path / "figure.png"
    result = figures.run(config, **scene, figure=out)
    image = read_png(out)
    labels = [label for label, _ in result["legend"]]
    # ceiling cut away; matched ids take their class's colour; id 7 unmatched; 50 unlabelled points
    assert labels == ["floor", "wall", "table", "unmatched prediction", "unlabelled"]
    assert (image.shape[1], image.shape[0]) == figures.sheet_size(config, len(labels)) == result["size"]
    palette = figures.class_palette(len(CLASS_NAMES))
    for row in range(2):
        for column in range(3):
            x, y = figures.panel_origin(config, row, column)
            panel = image[y + 2 : y + config.panel_height - 2, x + 2 : x + config.panel_width - 2]
            drawn = (panel != 255).any(axis=-1).mean()
            assert 0.05 < drawn < 0.99, (row, column, drawn)
            if column == 1:  # ground truth: floor colour present, ceiling colour absent (cut)
                assert (panel == palette[1]).all(axis=-1).any()
                assert not (panel == palette[0]).all(axis=-1).any()
            if column == 2:  # predictions in matched colours: floor's colour, and the unmatched grey
                assert (panel == palette[1]).all(axis=-1).any()
                assert (panel == figures.UNMATCHED_COLOUR).all(axis=-1).any()
    legend_top = figures.panel_origin(config, 2, 0)[1]
    legend = image[legend_top:]
    for _, colour in result["legend"]:
        assert (legend == colour).all(axis=-1).sum() >= 25  # a solid swatch per entry


def test_top_view_sees_floor_not_ceiling(scene):
    xyz, _, gt = synthetic_room()
    config = figures.FiguresConfig(panel_width=80, panel_height=60, cut_height_fraction=1.0)
    index = figures.render_index(xyz.astype(np.float64), np.array([0.0, 0.0, 1.0]), config)
    top = gt[index[0][index[0] >= 0]]
    assert (top == 0).mean() > 0.9  # nothing cut: the top view shows the ceiling
    keep = figures.keep_below_ceiling(xyz, np.array([0.0, 0.0, 1.0]), 0.8)
    assert not keep[gt == 0].any() and keep[gt == 1].all() and keep[gt == 3].all()


def test_colour_pred_matches_gt_colours():
    palette = figures.class_palette(3)
    matched = figures.matched_class_of_pred({"1": "b", 0: "c"}, ["a", "b", "c"], 3)
    assert matched.tolist() == [2, 1, -1]
    colours = figures.colour_pred(np.array([0, 1, 2, -1]), matched, palette)
    assert (colours[0] == palette[2]).all() and (colours[1] == palette[1]).all()
    assert (colours[2:] == figures.UNMATCHED_COLOUR).all()


def unlabelled_scene(tmp_path, labelled_dataset=False):
    """The synthetic room without labels, predicted ids 0..3 (and a few points without a class), as evaluate
    leaves it: gt.h5 all -1 and miou.json ``"labelled": false`` (or, with ``labelled_dataset``, a matched one)."""
    from pointgs_stages import evaluate

    xyz, rgb, gt = synthetic_room()
    pred = np.array([2, 0, 3, 1])[np.maximum(gt, 0)].astype(np.int32)
    pred[gt < 0] = 0  # the room's unlabelled points are floor points
    pred[:30] = -1
    points = write_h5(tmp_path / "points.h5", "ingest", {"xyz": xyz, "rgb": rgb}, attrs={"scene": "scan"})
    gt_path = write_h5(tmp_path / "gt.h5", "ingest_gt", {"labels": np.full(len(gt), -1, np.int32)},
                       attrs={"scene": "scan", "class_names": CLASS_NAMES, "has_labels": False})  # fmt: skip
    classes = write_h5(tmp_path / "classes.h5", "group", {"scenes/scan/pred": pred},
                       attrs={"scenes": ["scan"], "num_classes": 4})  # fmt: skip
    metrics = tmp_path / "miou.json"
    if labelled_dataset:
        metrics.write_text(json.dumps({"labelled": True, "miou": 50.0, "matching": {"0": "wall", "1": "floor"}}))
    else:
        evaluate.write_json(metrics, evaluate.unlabelled_summary({"scan": pred}, 4)[0])
    return {"points": points, "gt": gt_path, "classes": classes, "metrics": metrics}, pred


def test_unlabelled_scene_shows_rgb_and_prediction_in_class_colours(tmp_path):
    files, pred = unlabelled_scene(tmp_path)
    config = figures.FiguresConfig(panel_width=120, panel_height=90)
    out = tmp_path / "scan.png"
    result = figures.run(config, **files, figure=out)
    assert result["columns"] == ("RGB", "prediction (class colours)")
    assert not any("matched" in c or "ground truth" in c for c in result["columns"])
    labels = [label for label, _ in result["legend"]]
    # the ceiling (id 2) is cut away; the 30 points without a class are on the floor (drawn)
    assert labels == ["class 0", "class 1", "class 3", "no class"]
    image = read_png(out)
    assert (image.shape[1], image.shape[0]) == figures.sheet_size(config, len(labels), 2) == result["size"]
    palette = figures.class_palette(4)
    for row in range(2):
        x, y = figures.panel_origin(config, row, 1)
        panel = image[y + 2 : y + config.panel_height - 2, x + 2 : x + config.panel_width - 2]
        for k in (0, 1, 3):  # each predicted class in its own palette colour
            assert (panel == palette[k]).all(axis=-1).any(), (row, k)
        assert not (panel == figures.UNLABELLED_COLOUR).all(axis=-1).any()
    # there is no third panel column: the sheet ends a gap right of the prediction panel
    x, _ = figures.panel_origin(config, 0, 1)
    assert image.shape[1] == x + config.panel_width + figures.GAP_PX
    colours = figures.colour_own(np.array([3, 0, -1]), 4)
    assert (colours[0] == palette[3]).all() and (colours[1] == palette[0]).all()
    assert (colours[2] == figures.UNMATCHED_COLOUR).all()


def test_unlabelled_scene_of_a_labelled_dataset_keeps_matched_colours(tmp_path):
    files, _ = unlabelled_scene(tmp_path, labelled_dataset=True)
    config = figures.FiguresConfig(panel_width=80, panel_height=60)
    result = figures.run(config, **files, figure=tmp_path / "scan.png")
    assert result["columns"] == ("RGB", "prediction (matched colours)")
    # ids 0 and 1 are matched to wall and floor, 3 is unmatched; no "unlabelled" entry for the missing column
    assert [label for label, _ in result["legend"]] == ["floor", "wall", "unmatched prediction"]


def test_bad_inputs(scene, tmp_path):
    out = tmp_path / "bad.png"
    config = figures.FiguresConfig(panel_width=60, panel_height=40)
    short = write_h5(tmp_path / "short.h5", "group", {"scenes/room/pred": np.zeros(10, np.int32)},
                     attrs={"scenes": ["room"], "num_classes": 4})  # fmt: skip
    with pytest.raises(InputError, match="point counts differ"):
        figures.run(config, **{**scene, "classes": short}, figure=out)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text(json.dumps({"miou": 1.0, "matching": {"0": "sofa"}}))
    with pytest.raises(InputError, match="sofa"):
        figures.run(config, **{**scene, "metrics": bad_json}, figure=out)
    bad_json.write_text("{}")
    with pytest.raises(InputError, match="matching"):
        figures.run(config, **{**scene, "metrics": bad_json}, figure=out)
    with pytest.raises(ConfigError, match="figures.cut_height_fraction"):
        figures.run(figures.FiguresConfig(cut_height_fraction=0.0), **scene, figure=out)
    assert not out.exists()


def test_cli_exit_status(scene, tmp_path):
    out = tmp_path / "cli.png"
    argv = [f"--{k}={v}" for k, v in scene.items()] + [f"--figure={out}", '--config={"panel_width": 50}']
    assert figures.main(argv) == 0 and out.is_file()
    assert figures.main(argv[:-1] + ['--config={"panel_widht": 50}']) == 2


def test_metrics_table(tmp_path):
    def metrics(miou):
        return {"miou": miou, "oacc": 80.0, "macc": 55.5, "num_pred": 5, "num_points": 100, "protocol": "p",
                "per_class_iou": {"floor": 90.0, "wall": float("nan")}, "per_class_acc": {"floor": 95.0}}  # fmt: skip

    (tmp_path / "m.json").write_text(json.dumps(metrics(42.25)))
    base = metrics(12.0)
    base["oracle_grouping"] = {"miou": 77.7, "oacc": 90.0, "macc": 80.0, "segments_per_scene": 95.0}
    (tmp_path / "b.json").write_text(json.dumps(base))
    fit = tmp_path / "results" / "room_1" / "p0" / "fit.json"
    fit.parent.mkdir(parents=True)
    fit.write_text(json.dumps({"psnr_heldout": 24.56, "psnr_train": 26.0, "n_final": 900}))
    table, summary = tmp_path / "t.html", tmp_path / "s.tsv"
    tables = metrics_table.run(metrics_table.MetricsTableConfig(dataset="tiny"), metrics=tmp_path / "m.json",
                               baseline=tmp_path / "b.json", fit=[fit], table=table, summary=summary)  # fmt: skip
    assert tables["summary"][1][:2] == ["PointGS", "42.2"] and tables["summary"][2][1] == "12.0"
    assert tables["per_class"][2] == ["wall"] + ["–"] * 8
    # as run beside the oracle grouping; a miou.json without it (older runs) shows dashes
    assert tables["summary"][0][6:] == ["oracle mIoU", "oracle oAcc", "oracle mAcc", "segments per scene",
                                        "mean completeness"]  # fmt: skip
    assert tables["summary"][2][6:] == ["77.7", "90.0", "80.0", "95.0", "–"] and tables["summary"][1][6] == "–"
    assert tables["fit"][1][:4] == ["room_1", "p0", "24.6", "26.0"]
    page = table.read_text()
    assert "<table>" in page and "room_1" in page and "geometric baseline" in page
    assert summary.read_text().splitlines()[0].split("\t")[:4] == ["method", "mIoU", "oAcc", "mAcc"]
    (tmp_path / "b.json").write_text(json.dumps({"miou": 1.0}))
    with pytest.raises(InputError, match="b.json.*oacc"):
        metrics_table.run(metrics_table.MetricsTableConfig(), metrics=tmp_path / "m.json",
                          baseline=tmp_path / "b.json", fit=[], table=table, summary=summary)  # fmt: skip


def test_metrics_table_fragmentation(tmp_path):
    def metrics(floor_completeness, floor_pieces):
        return {
            "labelled": True, "miou": 40.0, "oacc": 70.0, "macc": 50.0, "num_pred": 3, "num_points": 1200,
            "scenes": ["a", "b"],
            "scene_spread": {"effective_scenes": 1.94, "mean_effective_scenes": 1.21, "classes_in_one_scene": 2,
                             "ground_truth": {"effective_scenes": 1.94, "mean_effective_scenes": 1.8,
                                              "classes_in_one_scene": 0}},
            "per_class_iou": {"floor": 32.0, "wall": 30.8, "chair": 5.0}, "per_class_acc": {},
            "fragmentation": {
                "mean_completeness": 61.0, "mean_completeness_pooled": 48.0,
                "per_class": {
                    "floor": {"completeness": floor_completeness, "completeness_pooled": 45.0,
                              "segments_for_90": floor_pieces, "largest_segment_share": 21.0},
                    "wall": {"completeness": 55.5, "segments_for_90": 9.0, "largest_segment_share": 30.0},
                    "chair": {"completeness": None, "segments_for_90": None},
                },
            },
        }  # fmt: skip

    (tmp_path / "m.json").write_text(json.dumps(metrics(70.0, 2.5)))
    (tmp_path / "b.json").write_text(json.dumps(metrics(95.0, 17.0)))
    table, summary = tmp_path / "t.html", tmp_path / "s.tsv"
    tables = metrics_table.run(metrics_table.MetricsTableConfig(dataset="d"), metrics=tmp_path / "m.json",
                               baseline=tmp_path / "b.json", fit=[], table=table, summary=summary)  # fmt: skip
    rows = tables["fragmentation"]
    assert rows[0] == ["method", "mean completeness", "mean completeness pooled",
                       "floor IoU", "floor completeness", "floor segments for 90 %", "floor largest segment",
                       "wall IoU", "wall completeness", "wall segments for 90 %", "wall largest segment"]  # fmt: skip
    assert rows[1] == ["PointGS", "61.0", "48.0", "32.0", "70.0", "2.5", "21.0", "30.8", "55.5", "9.0", "30.0"]
    assert rows[2][4:6] == ["95.0", "17.0"]
    assert tables["summary"][1][-1] == "61.0"
    # per class: completeness and segments of both methods; the chair has none (null)
    assert tables["per_class"][1][5:] == ["70.0", "95.0", "2.5", "17.0"]
    assert tables["per_class"][3][5:] == ["–"] * 4
    page = table.read_text()
    assert "<h3>Fragmentation</h3>" in page and "floor segments for 90 %" in page
    assert "<h3>Scene spread</h3>" in page
    assert tables["scene_spread"][0] == ["method", "scenes", "effective scenes of the data",
                                         "mean effective scenes per class", "classes in one scene"]  # fmt: skip
    assert tables["scene_spread"][1] == ["PointGS", "2", "1.9", "1.2", "2"]
    assert tables["scene_spread"][3] == ["true classes", "2", "1.9", "1.8", "0"]
    # a dataset without the surface classes has no surface columns
    tables = metrics_table.build_tables(metrics(70.0, 2.5), metrics(1.0, 1.0), [], 1, ("ceiling",))
    assert tables["fragmentation"][0] == ["method", "mean completeness", "mean completeness pooled"]


def test_metrics_table_of_unlabelled_data(tmp_path):
    def unlabelled(sizes):
        return {"labelled": False, "scenes": ["scan"], "points": sum(sizes), "num_pred": len(sizes),
                "classes_predicted": sum(1 for n in sizes if n), "unassigned_points": 0,
                "points_per_class": {str(k): n for k, n in enumerate(sizes)}}  # fmt: skip

    (tmp_path / "m.json").write_text(json.dumps(unlabelled([600, 0, 400])))
    (tmp_path / "b.json").write_text(json.dumps(unlabelled([250, 250, 250, 250])))
    table, summary = tmp_path / "t.html", tmp_path / "s.tsv"
    tables = metrics_table.run(metrics_table.MetricsTableConfig(dataset="scan"), metrics=tmp_path / "m.json",
                               baseline=tmp_path / "b.json", fit=[], table=table, summary=summary)  # fmt: skip
    assert set(tables) == {"summary", "scene_spread", "fit"}
    # files without a scene spread (before it was written) show dashes
    assert tables["scene_spread"][1] == ["PointGS", "1", "–", "–", "–"]
    assert tables["summary"][1] == ["PointGS", "1", "1000", "2", "0: 60.0, 2: 40.0"]
    assert tables["summary"][2][:4] == ["geometric baseline", "1", "1000", "4"]
    page = table.read_text()
    assert "nothing to score" in page and "oracle" not in page and "matched" not in page
    assert summary.read_text().splitlines()[0].split("\t")[:3] == ["method", "scenes", "points"]
    (tmp_path / "m.json").write_text(json.dumps({"labelled": False}))
    with pytest.raises(InputError, match="m.json.*points"):
        metrics_table.run(metrics_table.MetricsTableConfig(), metrics=tmp_path / "m.json",
                          baseline=tmp_path / "b.json", fit=[], table=table, summary=summary)  # fmt: skip


def test_sweep_table_refuses_unlabelled_data_by_name(tmp_path):
    from pointgs_stages import evaluate

    path = tmp_path / "miou.json"
    evaluate.write_json(path, evaluate.unlabelled_summary({"scan": np.array([0, 1, 1])}, 2)[0])
    with pytest.raises(InputError, match="miou.json: the data has no labels"):
        sweep.read_metrics(path)


@pytest.mark.slow
def test_workflow_report_of_tiny(tiny_run):
    """The report rules on the real tiny DAG: figures of both methods, the metrics page, and the HTML report."""
    from helpers import run_snakemake

    run_snakemake(tiny_run, "-j2", "results/tiny/figures.done")
    results = tiny_run / "results" / "tiny"
    for method in ("pointgs", "baseline"):
        sheets = list((results / "figures" / method).glob("*.png"))
        assert sheets and all(read_png(sheet).shape[1] > 600 for sheet in sheets)
    assert "3D-GS fit per part" in (results / "metrics.html").read_text()
    run_snakemake(tiny_run, "--report", str(tiny_run / "report.html"), "results/tiny/figures.done")
    page = (tiny_run / "report.html").read_text()
    assert "Segmented clouds" in page and "Segmented point cloud of scene" in page


def test_long_title_fits_a_two_column_sheet(tmp_path):
    """An unlabelled scan's sheet has two columns: its title, longer than the sheet at the usual size, is shrunk to
    fit, so no glyph touches the sheet's edges and the title's band still holds text."""
    config = figures.FiguresConfig()
    panels = np.full((2, 2, config.panel_height, config.panel_width, 3), 255, np.uint8)
    title = "PointGS: scene scene0000_00_vh_clean_2 (81,369 points, 20 predicted classes; no labels, not scored)"
    out = tmp_path / "sheet.png"
    figures.draw_sheet(out, panels, [], title, config, figures.COLUMNS_UNLABELLED)
    band = read_png(out)[: figures.TITLE_PX]
    dark = (band < 128).any(axis=-1)
    columns = np.nonzero(dark.any(axis=0))[0]
    assert columns.size > 100, "the title is missing"
    assert columns.min() >= figures.GAP_PX and columns.max() < band.shape[1] - figures.GAP_PX, (columns.min(),
                                                                                                 columns.max())
    # a short title keeps its size
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7.58, 6.0), dpi=100)
    text = fig.text(0.5, 0.5, "short", fontsize=figures.TITLE_PT)
    assert figures.fit_text_width(fig, text, 700) == figures.TITLE_PT
    plt.close(fig)
