"""The 3D viewer page: its data on small scenes, its bad inputs, and the tiny dataset's page in a real browser."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest

from pointgs_stages import evaluate
from pointgs_stages.errors import ConfigError, PointGSError
from pointgs_stages.io import labels, write_h5
from pointgs_stages.report import browser, figures, viewer

CLASS_NAMES = ["ceiling", "floor", "wall", "table", "clutter"]


@pytest.fixture(autouse=True)
def stand_in_three(tmp_path, monkeypatch, request):
    """A stand-in for three.js (its files' names and the one import the page renames), so that the page's data is
    tested where npm did not install the real one; the browser test uses the real one."""
    if "tiny_run" in request.fixturenames:
        return
    home = tmp_path / "three"
    for name in viewer.THREE_MODULES.values():
        (home / name).parent.mkdir(parents=True, exist_ok=True)
        (home / name).write_text("export const REVISION = '0';\n")
    (home / viewer.THREE_MODULES["three"]).write_text("export { REVISION } from './three.core.js';\n")
    (home / "package.json").write_text('{"version": "0.0.0"}')
    monkeypatch.setenv("POINTGS_THREE_DIR", str(home))


def room(seed: int, n: int = 800):
    """A box room (floor, ceiling, a wall, a table top), labels per surface and a few unlabelled points."""
    rng = np.random.default_rng(seed)
    floor = np.c_[rng.uniform(0, 4, n), rng.uniform(0, 3, n), np.zeros(n)]
    ceiling = np.c_[rng.uniform(0, 4, n), rng.uniform(0, 3, n), np.full(n, 2.5)]
    wall = np.c_[np.zeros(n), rng.uniform(0, 3, n), rng.uniform(0, 2.5, n)]
    table = np.c_[rng.uniform(1.5, 2.5, n // 4), rng.uniform(1, 2, n // 4), np.full(n // 4, 0.75)]
    xyz = np.concatenate([floor, ceiling, wall, table]).astype(np.float32)
    gt = np.repeat([1, 0, 2, 3], [n, n, n, n // 4]).astype(np.int32)
    gt[:20] = -1
    rgb = rng.integers(0, 256, (len(xyz), 3)).astype(np.uint8)
    return xyz, rgb, gt


def write_dataset(tmp_path, scenes=("room_a", "room_b"), labelled=True, drop_clutter=False):
    """Points, gt.h5, both methods' classes.h5 and evaluate's miou.json of a small dataset; the CLI's paths.

    PointGS: a permutation of the true classes, half the table in an extra id 5 (unmatched); segments split each
    class at x = 2. The baseline: everything in its ids 0 and 1. With ``drop_clutter`` 40 floor points are clutter,
    which evaluate leaves out.
    """
    paths = {"points": [], "gt": []}
    pointgs, segments, baseline = {}, {}, {}
    for i, scene in enumerate(scenes):
        xyz, rgb, gt = room(i)
        if drop_clutter:
            gt[20:60] = CLASS_NAMES.index("clutter")
        pred = np.array([2, 0, 3, 1, 4])[np.maximum(gt, 0)].astype(np.int32)
        pred[(gt == 3) & (np.arange(len(gt)) % 2 == 0)] = 5
        pointgs[scene], segments[scene] = pred, (pred * 2 + (xyz[:, 0] > 2)).astype(np.int32)
        baseline[scene] = (xyz[:, 2] > 1.0).astype(np.int32)
        labels = gt if labelled else np.full(len(gt), -1, np.int32)
        paths["points"].append(write_h5(tmp_path / scene / "points.h5", "ingest", {"xyz": xyz, "rgb": rgb},
                                        attrs={"scene": scene}))  # fmt: skip
        attrs = {"scene": scene, "class_names": CLASS_NAMES, "has_labels": labelled}
        paths["gt"].append(write_h5(tmp_path / scene / "gt.h5", "ingest_gt", {"labels": labels}, attrs=attrs))
    for name, folder, pred, k in (("", tmp_path, pointgs, 6), ("baseline_", tmp_path / "baseline", baseline, 2)):
        data = {f"scenes/{s}/pred": p for s, p in pred.items()}
        if not name:
            data.update({f"scenes/{s}/segments": q for s, q in segments.items()})
        classes = write_h5(folder / "classes.h5", "group", data, attrs={"scenes": list(scenes), "num_classes": k})
        gt_flags = [flag for g in paths["gt"] for flag in ("--gt", str(g))]
        assert evaluate.main(["--classes", str(classes), *gt_flags, "--metrics", str(folder / "miou.json"),
                              "--per-scene", str(folder / "per_scene.json"), "--confusion",
                              str(folder / "confusion.png"), "--config",
                              json.dumps({"drop_clutter": drop_clutter})]) == 0  # fmt: skip
        paths[f"{name}classes"], paths[f"{name}metrics"] = classes, folder / "miou.json"
    return paths


def page_data(path):
    """The page's meta block and its scene blocks, as the page's script reads them."""
    text = path.read_text()
    blocks = dict(re.findall(r'<script type="application/json" id="([^"]+)">(.*?)</script>', text, re.S))
    meta = json.loads(blocks.pop("meta"))
    return text, meta, [json.loads(blocks[f"scene-{i}"]) for i in range(len(meta["scenes"]))]


def decoded(layer, n):
    """Per-point colours of a layer as the page's script computes them. [n, 3] uint8."""
    raw = np.frombuffer(base64.b64decode(layer["index"]), "<" + layer["dtype"])
    assert raw.size == n
    return np.asarray(layer["palette"], np.uint8).reshape(-1, 3)[raw]


def test_labelled_page_has_every_layer_the_matched_colours_and_the_scene_scores(tmp_path):
    paths = write_dataset(tmp_path)
    page = tmp_path / "viewer" / "index.html"
    result = viewer.run(viewer.ViewerConfig(dataset="two rooms"), **paths, page=page)
    text, meta, scenes = page_data(page)
    assert result["bytes"] == page.stat().st_size
    # nothing to fetch: no element loads a file or an address, three.js comes as data: modules
    assert not re.search(r"<(script|link|img|iframe)[^>]*\s(src|href)=", text)
    assert '<script type="importmap">' in text and "data:text/javascript;base64," in text
    assert meta["title"] == "two rooms: PointGS in 3D"
    info = meta["scenes"][0]
    assert info["layers"] == ["rgb", "pointgs", "segments", "baseline", "gt", "correct"]
    assert info["note"] == f"all {info['points']:,} points shown"
    layers = scenes[0]["layers"]
    n = info["shown"]
    # PointGS id 2 is matched to the ceiling (class 0): its points take the ceiling's colour of the pictures
    xyz, _, gt = room(0)
    palette = figures.class_palette(len(CLASS_NAMES))
    colours = decoded(layers["pointgs"], n)
    assert (colours[gt == 0] == palette[0]).all() and (colours[gt == 2] == palette[2]).all()
    names = [entry["label"] for entry in layers["pointgs"]["legend"]]
    assert names == ["ceiling", "floor", "wall", "table", "unmatched"]
    assert layers["pointgs"]["legend"][-1]["rgb"] == figures.UNMATCHED_COLOUR.tolist()
    metrics = json.loads(paths["metrics"].read_text())
    dataset_iou, scene_iou = layers["pointgs"]["legend"][3]["detail"].split(" · ")
    assert float(dataset_iou) == pytest.approx(metrics["per_class_iou"]["table"], abs=0.05)
    # ground truth: unlabelled points light grey; right / wrong: half the table is wrong (its unmatched id)
    assert (decoded(layers["gt"], n)[gt < 0] == figures.UNLABELLED_COLOUR).all()
    verdict = decoded(layers["correct"], n)
    assert (verdict[gt == 1] == viewer.RIGHT_COLOUR).all()
    assert (verdict[gt == 3] == viewer.WRONG_COLOUR).any(axis=-1).mean() == pytest.approx(0.5, abs=0.01)
    # the corner: under the dataset's match and under the scene's own, as per_scene.json has it
    per_scene = json.loads((tmp_path / "per_scene.json").read_text())["scenes"]["room_a"]["pred"]
    (name, strict, matched), baseline_row = info["metrics"]
    assert name == "PointGS" and float(matched) == pytest.approx(per_scene["miou"], abs=0.05)
    pred = labels.read_classes(paths["classes"], ["room_a"])[0]["room_a"]
    mapping = figures.matched_class_of_pred(metrics["matching"], CLASS_NAMES, 6)
    alone = evaluate.metrics_from_histogram(evaluate.confusion_histogram(gt, pred, 5, 6), CLASS_NAMES, mapping)
    assert float(strict) == pytest.approx(alone["miou"], abs=0.05)
    assert float(strict) == pytest.approx(metrics["per_scene_miou"]["room_a"]["strict"], abs=0.05)
    assert baseline_row[0] == "baseline"
    # positions come back within the quantisation step
    grid = np.frombuffer(base64.b64decode(scenes[0]["xyz"]), "<u2").reshape(-1, 3)
    back = np.asarray(scenes[0]["low"]) + grid * np.asarray(scenes[0]["step"])
    assert np.abs(back - xyz).max() <= np.max(scenes[0]["step"])


def test_clutter_dropped_by_evaluate_is_not_scored_on_the_page(tmp_path):
    paths = write_dataset(tmp_path, drop_clutter=True)
    viewer.run(viewer.ViewerConfig(), **paths, page=tmp_path / "page.html")
    _, meta, scenes = page_data(tmp_path / "page.html")
    layers = scenes[0]["layers"]
    assert [entry["label"] for entry in layers["gt"]["legend"]][-2:] == ["clutter (not scored)", "unlabelled"]
    verdict = decoded(layers["correct"], meta["scenes"][0]["shown"])
    assert (verdict[20:60] == figures.UNLABELLED_COLOUR).all()  # clutter points: not scored
    per_scene = json.loads((tmp_path / "per_scene.json").read_text())["scenes"]["room_a"]["pred"]
    assert float(meta["scenes"][0]["metrics"][0][2]) == pytest.approx(per_scene["miou"], abs=0.05)


def test_a_scene_over_the_cap_is_subsampled_and_the_page_says_by_how_much(tmp_path):
    paths = write_dataset(tmp_path)
    page = tmp_path / "page.html"
    result = viewer.run(viewer.ViewerConfig(max_points=1000, seed=3), **paths, page=page)
    _, meta, scenes = page_data(page)
    info = meta["scenes"][0]
    assert info["shown"] == 1000 and info["points"] == 2600
    assert info["note"].startswith("1,000 of 2,600 points shown (38.5 %): a random subsample (seed 3)")
    assert result["scenes"][0]["shown"] == 1000
    for layer in scenes[0]["layers"].values():
        if "index" in layer:
            decoded(layer, 1000)
    # the page's own cap shares its points between the scenes
    viewer.run(viewer.ViewerConfig(max_page_points=1200), **paths, page=page)
    assert [s["shown"] for s in page_data(page)[1]["scenes"]] == [600, 600]
    # the same seed draws the same points
    assert (viewer.subsample(2600, 1000, 3) == viewer.subsample(2600, 1000, 3)).all()


def test_unlabelled_page_has_rgb_classes_in_their_own_colours_and_segments(tmp_path):
    paths = write_dataset(tmp_path, scenes=("scan",), labelled=False)
    page = tmp_path / "page.html"
    viewer.run(viewer.ViewerConfig(), **paths, page=page)
    _, meta, scenes = page_data(page)
    info = meta["scenes"][0]
    assert info["layers"] == ["rgb", "pointgs", "segments"] and info["metrics"] == []
    assert "not scored" in meta["subtitle"] and info["unscored"]
    legend = scenes[0]["layers"]["pointgs"]["legend"]
    assert [entry["label"] for entry in legend] == [f"class {k}" for k in (0, 1, 2, 3, 5)]  # no point in class 4
    assert legend[0]["rgb"] == figures.class_palette(6)[0].tolist() and "points" in legend[0]["detail"]


def test_missing_classes_are_named_in_one_line(tmp_path, capsys):
    paths = write_dataset(tmp_path, scenes=("room_a",))
    paths["classes"].unlink()
    argv = ["--points", str(paths["points"][0]), "--gt", str(paths["gt"][0]), "--classes", str(paths["classes"]),
            "--metrics", str(paths["metrics"]), "--page", str(tmp_path / "page.html")]  # fmt: skip
    assert viewer.main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith(f"error: {paths['classes']}: file not found") and "snakemake" in lines[-1]
    assert not (tmp_path / "page.html").exists()


def test_bad_config_and_a_missing_three_js_are_refused(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match="viewer.max_points"):
        viewer.ViewerConfig(max_points=0).validate()
    with pytest.raises(ConfigError, match="viewer.cut_height_fraction"):
        viewer.ViewerConfig(cut_height_fraction=1.5).validate()
    paths = write_dataset(tmp_path, scenes=("room_a",))
    monkeypatch.setenv("POINTGS_THREE_DIR", str(tmp_path / "nowhere"))
    with pytest.raises(PointGSError, match="three.js is not installed .*env.sh"):
        viewer.run(viewer.ViewerConfig(), **paths, page=tmp_path / "page.html")
    assert not (tmp_path / "page.html").exists()


# ------------------------------------------------------------------ in a real browser


def screenshot_pixels(path):
    import matplotlib.image

    return (matplotlib.image.imread(str(path))[..., :3] * 255).round().astype(np.uint8)


@pytest.mark.slow
def test_tiny_page_in_headless_chromium(tiny_run, tmp_path):
    """The tiny dataset's page opened from disk in headless Chromium: two layers drawn, no JavaScript error, each
    screenshot shows the scene, and the layers differ."""
    from helpers import run_snakemake

    if browser.find_chromium() is None:
        pytest.skip("Chromium is not installed (apt-get install chromium; .ci/run installs it where it can)")
    try:
        viewer.three_modules()
    except PointGSError as exc:
        pytest.skip(str(exc))
    run_snakemake(tiny_run, "-j2", "results/tiny/viewer.done")
    page = tiny_run / "results" / "tiny" / "viewer" / "index.html"
    background = np.array([0x1F, 0x23, 0x29], np.uint8)  # viewer.BACKGROUND
    shots = {}
    with browser.Browser(width=1000, height=700) as chromium:
        chromium.open(f"{page}#layer=pointgs")
        chromium.wait_for("window.viewer && window.viewer.firstDrawMs", timeout=180)
        for layer in ("pointgs", "gt"):
            if layer != "pointgs":  # the second layer through the page's address, as a link would open it
                chromium.evaluate(f"location.hash = 'layer={layer}'")
                chromium.wait_for(f"viewer.state.layer === '{layer}'")
            chromium.evaluate("new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)))", True)
            shots[layer] = screenshot_pixels(chromium.screenshot(tmp_path / f"tiny_{layer}.png"))
        errors = list(chromium.errors) + chromium.evaluate("window.viewerErrors")
        legend = chromium.evaluate("document.getElementById('legend').textContent")
    assert not errors, errors
    assert "floor" in legend
    for layer, image in shots.items():
        canvas = image[:, 300:670]  # right of the side panel, left of the scores and the note
        drawn = ~(canvas == background).all(axis=-1)
        assert drawn.mean() > 0.02, f"{layer}: the screenshot shows no scene ({drawn.mean():.3f} of the view drawn)"
        assert len(np.unique(canvas[drawn].reshape(-1, 3), axis=0)) > 3, f"{layer}: one flat colour"
    differ = (shots["pointgs"][:, 300:670] != shots["gt"][:, 300:670]).any(axis=-1).mean()
    assert differ > 0.002, f"the two layers give the same pixels ({differ:.4f} differ)"
