"""Benchmark of the distill stage at a realistic size: a synthetic room of ~100k Gaussians, 150 views of 256x256.

Masks are synthetic (the bench does not depend on the segment stage): the room is made of known parts (floor,
ceiling, four walls, boxes of furniture, each box's top and sides), each view's pixel shows the part of the
Gaussian with the largest compositing weight, and masks are written at three granularities (box face, box,
group of boxes / whole wall) with the 3D diagonal of the part as the mask scale.

Runs the stage exactly as the workflow does (``pointgs_stages.distill.stage.run`` on files) and prints wall time
(setup with the rasterizer's and the pooling's shares, training), seconds per iteration, CPU seconds, peak RSS and
the stored weights' size. The machine may be shared: CPU seconds and the load average are printed next to the wall
times.

    .venv/bin/python bench/distill.py                       # defaults: 100k Gaussians, 150 views, stage defaults
    .venv/bin/python bench/distill.py --gaussians 20000 --views 30 --iterations 200 --threads 2
"""

from __future__ import annotations

import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import bench_parser, emit, machine, timed  # noqa: E402


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    w2c = np.eye(4)
    w2c[:3, :3] = rotation
    w2c[:3, 3] = -rotation @ eye
    return w2c.astype(np.float32)


def synthetic_room(n_gaussians: int, rng: np.random.Generator):
    """Gaussians on the surfaces of a 7 x 6 x 3 m room with 12 boxes; returns means, part ids, and part tables."""
    size = np.array([7.0, 6.0, 3.0])
    boxes = []
    for g in range(4):  # four groups of three boxes (a table and two chairs, say)
        centre = rng.uniform([1.2, 1.2], size[:2] - 1.2)
        for b in range(3):
            offset = rng.uniform(-0.7, 0.7, 2) if b else np.zeros(2)
            extent = rng.uniform([0.4, 0.4, 0.4], [1.2, 1.0, 0.9]) if b == 0 else rng.uniform(0.3, 0.5, 3)
            lo = np.concatenate([centre + offset - extent[:2] / 2, [0.0]])
            boxes.append((lo, lo + extent, g))
    # part table: (fine id, object id, group id) per surface part; room surfaces are single-level parts
    faces, owners = [], []
    room_area = 2 * (size[0] * size[1] + size[0] * size[2] + size[1] * size[2])
    box_areas = [2 * ((hi - lo)[0] * (hi - lo)[1] + (hi - lo)[0] * (hi - lo)[2] + (hi - lo)[1] * (hi - lo)[2]) for lo, hi, _ in boxes]
    total = room_area + sum(box_areas)
    points, part_of = [], []
    fine, obj, grp, diag = [], [], [], []

    def add_face(lo, hi, axis, value, fine_id, n):
        u = rng.uniform(lo, hi, (n, 3))
        u[:, axis] = value
        points.append(u)
        part_of.append(np.full(n, fine_id))

    part = 0
    n_room = int(n_gaussians * room_area / total)
    for axis, value in [(2, 0.0), (2, size[2]), (0, 0.0), (0, size[0]), (1, 0.0), (1, size[1])]:
        extent = np.delete(size, axis)
        n = int(n_room * extent[0] * extent[1] / (room_area / 2) / 2)
        add_face(np.zeros(3), size, axis, value, part, n)
        fine.append(part), obj.append(part), grp.append(part), diag.append(float(np.linalg.norm(extent)))
        part += 1
    n_objects = part
    for b, ((lo, hi, g), area) in enumerate(zip(boxes, box_areas)):
        n_box = int(n_gaussians * area / total)
        ext = hi - lo
        for axis, value in [(2, hi[2]), (0, lo[0]), (0, hi[0]), (1, lo[1]), (1, hi[1])]:
            face = np.delete(ext, axis)
            add_face(lo, hi, axis, value, part, max(1, int(n_box * face[0] * face[1] / area * 1.2)))
            fine.append(part), obj.append(n_objects + b), grp.append(100 + g), diag.append(float(np.linalg.norm(face)))
            part += 1
    means = np.concatenate(points).astype(np.float32)
    part_of = np.concatenate(part_of)
    order = rng.permutation(len(means))[:n_gaussians]
    object_diag = {}
    group_diag = {}
    for lo, hi, g in boxes:
        object_diag[len(object_diag)] = float(np.linalg.norm(hi - lo))
    for g in range(4):
        members = [(lo, hi) for lo, hi, gg in boxes if gg == g]
        lo = np.min([m[0] for m in members], axis=0)
        hi = np.max([m[1] for m in members], axis=0)
        group_diag[100 + g] = float(np.linalg.norm(hi - lo))
    table = {"object": np.array(obj), "group": np.array(grp), "fine_scale": np.array(diag),
             "object_scale": object_diag, "group_scale": group_diag, "n_room": n_objects}  # fmt: skip
    return means[order], part_of[order], table, size


def make_inputs(directory: Path, n_gaussians: int, n_views: int, size: int, seed: int, backend: str):
    """Writes gaussians.ply, renders.h5 and masks.h5 of the synthetic room; returns their paths and timings."""
    import torch

    from pointgs_stages import splat
    from pointgs_stages.distill.view_weights import composite_view_weights
    from pointgs_stages.io import GaussianCloud, write_gaussians_ply, write_h5
    from pointgs_stages.io.masks import pack_masks

    rng = np.random.default_rng(seed)
    means, part_of, table, room = synthetic_room(n_gaussians, rng)
    n = len(means)
    cloud = GaussianCloud(
        means=means,
        sh_dc=rng.normal(0, 0.5, (n, 3)).astype(np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32),
        opacity_logits=rng.uniform(1.0, 4.0, n).astype(np.float32),
        log_scales=np.log(rng.uniform(0.015, 0.04, (n, 3))).astype(np.float32),
        quats=rng.normal(size=(n, 4)).astype(np.float32),
    )
    focal = size / (2 * np.tan(np.radians(35)))
    K = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1]], np.float32)
    w2cs = []
    centre = room / 2
    for v in range(n_views):
        eye = centre + np.array([rng.uniform(-2.5, 2.5), rng.uniform(-2, 2), rng.uniform(-0.2, 0.6)])
        target = np.array([rng.uniform(0.3, room[0] - 0.3), rng.uniform(0.3, room[1] - 0.3), rng.uniform(0.2, 1.5)])
        w2cs.append(_look_at(eye, target))
    w2cs = np.stack(w2cs)
    tensors = {
        "means": torch.from_numpy(means), "quats": torch.from_numpy(cloud.quats),
        "log_scales": torch.from_numpy(cloud.log_scales),
        "opacities": torch.sigmoid(torch.from_numpy(cloud.opacity_logits)),
    }  # fmt: skip
    start = time.perf_counter()
    masks, views, levels, scales = [], [], [], []
    obj_of = table["object"][part_of]
    grp_of = table["group"][part_of]
    for v in range(n_views):
        camera = splat.Camera(torch.from_numpy(w2cs[v]), torch.from_numpy(K), size, size)
        pixel, gauss, weight = composite_view_weights(tensors, camera, backend, 1.0 / 255, np.arange(size * size))
        top = np.full(size * size, -1, np.int64)
        best = np.zeros(size * size, np.float32)
        order = np.argsort(weight, kind="stable")  # heaviest written last
        top[pixel[order]] = gauss[order]
        best[pixel[order]] = weight[order]
        seen = top >= 0
        for level, ids, scale_of in [
            (0, part_of, lambda i: table["fine_scale"][i]),
            (1, obj_of, lambda i: table["fine_scale"][i] if i < table["n_room"] else table["object_scale"][i - table["n_room"]]),
            (2, grp_of, lambda i: table["fine_scale"][i] if i < table["n_room"] else table["group_scale"][i]),
        ]:
            label = np.where(seen, ids[np.maximum(top, 0)], -1)
            for value in np.unique(label[label >= 0]):
                if value < table["n_room"] and level > 0:
                    continue  # room surfaces are one mask, at level 0
                mask = (label == value).reshape(size, size)
                if mask.sum() >= 30:
                    masks.append(mask), views.append(v), levels.append(level), scales.append(scale_of(int(value)))
    mask_s = time.perf_counter() - start
    runs, offsets = pack_masks(masks)
    paths = {"gaussians": directory / "gaussians.ply", "renders": directory / "renders.h5", "masks": directory / "masks.h5"}
    write_gaussians_ply(paths["gaussians"], cloud)
    write_h5(paths["renders"], "render", {"K": K, "world_to_camera": w2cs},
             attrs={"width": size, "height": size, "n_gaussians": n})  # fmt: skip
    write_h5(
        paths["masks"], "segment",
        {"runs": runs, "offsets": offsets, "view": np.array(views, np.int32), "level": np.array(levels, np.int16),
         "area": np.array([m.sum() for m in masks], np.int32), "scale": np.array(scales, np.float32)},
        attrs={"width": size, "height": size, "n_views": n_views, "masker": "bench-synthetic", "dropped_no_depth": 0},
    )  # fmt: skip
    return paths, {"masks": len(masks), "mask_gen_s": mask_s}


def _time_stage_parts(stage) -> dict[str, float]:
    """Wraps the setup and training functions ``stage.run`` calls to time them (the stage itself only logs them)."""
    timings = {"prepare_s": 0.0, "composite_s": 0.0, "pool_s": 0.0, "train_s": 0.0, "train_iter_s": 0.0}
    prepare, composite, pool, train = (
        stage.prepare_views, stage.composite_view_weights, stage.pool_weights, stage.train_features
    )

    def accumulated(key, function):
        def wrapper(*args, **kwargs):
            with timed() as t:
                result = function(*args, **kwargs)
            timings[key] += t.wall
            return result

        return wrapper

    timed_composite = accumulated("composite_s", composite)
    stage.pool_weights = accumulated("pool_s", pool)
    stage.prepare_views = accumulated("prepare_s", lambda *a, **k: prepare(*a, composite=timed_composite, **k))
    timed_train_features = accumulated("train_s", train)

    def timed_train(*args, **kwargs):
        result = timed_train_features(*args, **kwargs)
        timings["train_iter_s"] += result.timings["train_s"]
        return result

    stage.train_features = timed_train
    return timings


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--gaussians", type=int, default=100_000)
    parser.add_argument("--views", type=int, default=150)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--iterations", type=int, default=None, help="default: the stage's default")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--backend", default="auto")
    parser.add_argument("--config", default="{}", help="extra distill config (JSON)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    # the package before torch, as in a stage's own process (pointgs_stages/__init__ sets the OpenMP wait policy)
    from pointgs_stages.cli import config_from_dict, set_threads, setup_logging
    from pointgs_stages.distill import stage
    from pointgs_stages.distill.config import DistillConfig

    set_threads(args.threads)
    setup_logging(None)
    from pointgs_stages.io import read_h5

    extra = json.loads(args.config)
    extra.setdefault("backend", args.backend)
    if args.iterations is not None:
        extra["iterations"] = args.iterations
    config = config_from_dict(DistillConfig, extra, "distill")
    timings = _time_stage_parts(stage)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with timed() as generation:
            paths, info = make_inputs(tmp, args.gaussians, args.views, args.size, args.seed, args.backend)
        gen_s = generation.wall
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        with timed() as run:
            stage.run(config, args.threads, features=tmp / "features.h5", **paths)
        wall, cpu = run.wall, run.cpu
        data, attrs = read_h5(tmp / "features.h5", "distill")
        # the stage logs its own split; recompute the training share from the per-iteration timing it stores
        params = attrs["params"]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    loss = data["loss"]
    load = (machine()["load_average"],)
    rows = [
        ("Gaussians", f"{args.gaussians:,}"),
        ("views x size", f"{args.views} x {args.size}x{args.size}"),
        ("masks (synthetic)", f"{info['masks']:,}"),
        ("iterations", f"{params['iterations']:,}"),
        ("pixels / scales per iter", f"{params['pixels_per_iter']} / {params['scales_per_iter']}"),
        ("threads", f"{args.threads}"),
        ("input generation (not the stage)", f"{gen_s:.1f} s"),
        ("stage wall time (setup + training + write)", f"{wall:.1f} s"),
        ("  setup: per-view weights (prepare_views)", f"{timings['prepare_s']:.1f} s"),
        ("    of which rasterizer (project + composite)", f"{timings['composite_s']:.1f} s"),
        ("    of which pooling (pool_weights)", f"{timings['pool_s']:.1f} s"),
        ("  training (kNN + iterations + output)", f"{timings['train_s']:.1f} s"),
        ("  seconds per iteration", f"{timings['train_iter_s'] / max(params['iterations'], 1):.3f} s"),
        ("stage CPU time (all threads)", f"{cpu:.1f} s"),
        ("compositing weights kept", f"{attrs['weights_mib']:.0f} MiB"),
        ("peak RSS (before stage -> after)", f"{rss_before:.0f} -> {peak:.0f} MiB"),
        ("loss first 50 -> last 50", f"{loss[:50].mean():.4f} -> {loss[-50:].mean():.4f}"),
        ("load average (1 min) at end", f"{load[0]:.1f}"),
    ]
    width = max(len(r[0]) for r in rows)
    result = {
        "gaussians": args.gaussians, "views": args.views, "size": args.size, "masks": info["masks"],
        "iterations": params["iterations"], "pixels_per_iter": params["pixels_per_iter"],
        "scales_per_iter": params["scales_per_iter"], "threads": args.threads, "input_generation_s": gen_s,
        "stage_wall_s": wall, "stage_cpu_s": cpu, **timings, "weights_mib": attrs["weights_mib"],
        "peak_rss_before_mib": rss_before, "peak_rss_mib": peak, "loss_first_50": float(loss[:50].mean()),
        "loss_last_50": float(loss[-50:].mean()), "machine": machine(),
    }  # fmt: skip
    return emit(args, result, lambda: "\ndistill benchmark\n" + "\n".join(f"  {n:<{width}}  {v}" for n, v in rows))


if __name__ == "__main__":
    sys.exit(main())
