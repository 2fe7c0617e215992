"""Rasteriser benchmark: reference vs cpu backend, forward and forward+backward, on Gaussians of a real room.

Gaussians sit on the surfaces of the real S3DIS room in ../shared (Annotations txt files read with numpy, ceiling left out,
voxel-downsampled to N, isotropic scale = the 3-nearest-neighbour spacing as 3D-GS initialises it, opacity
uniform in 0.1..0.9, colour from the points), seen by a camera outside the room, above and looking down into it.
Without ../shared a random synthetic box room is used instead (the table says which).

Forward+backward times the whole differentiable path fit uses: project_gaussians + rasterize + backward to means,
quaternions, log-scales, opacity logits and colours, each backend with its own projection (reference: torch
autograd; cpu: the numba projection kernels).

    .venv/bin/python bench/rasterizer.py [--threads 2] [--min-seconds 3]
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

# first: the package applies the numerics mode (POINTGS_NUMERICS) before numpy and numba load their dispatch
import pointgs_stages  # noqa: F401, I001
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import bench_parser, emit, machine, timed  # noqa: E402

ROOM = Path(__file__).resolve().parents[2] / "shared" / "data" / "s3dis_sample" / "Area_5" / "conferenceRoom_1"


def load_room_points(seed: int = 0) -> tuple[np.ndarray, np.ndarray, str]:
    """Points (xyz, rgb in [0,1]) of the real room, or a synthetic box room when the shared data is absent."""
    # the ceiling is left out so the camera above the room sees into it (tables, chairs, walls, floor)
    files = sorted(f for f in (ROOM / "Annotations").glob("*.txt") if not f.name.startswith("ceiling")) if ROOM.exists() else []
    if files:
        data = np.concatenate([np.loadtxt(f, dtype=np.float64, ndmin=2) for f in files])
        return data[:, :3], data[:, 3:6] / 255.0, f"S3DIS {ROOM.parent.name}/{ROOM.name} ({len(data):,} pts)"
    rng = np.random.default_rng(seed)
    n = 250_000
    size = np.array([8.0, 6.0, 3.0])
    xyz = rng.uniform(0, 1, (n, 3)) * size
    face = rng.integers(0, 5, n)  # no ceiling
    axis, side = np.array([0, 1, 2, 0, 1])[face], np.array([0, 0, 0, 1, 1])[face]
    xyz[np.arange(n), axis] = side * size[axis]
    return xyz, rng.uniform(0, 1, (n, 3)), "synthetic box room (../shared absent)"


def voxel_downsample(xyz: np.ndarray, rgb: np.ndarray, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """One point per voxel, voxel size shrunk until at least ``n`` voxels are occupied, then ``n`` of them at random."""
    rng = np.random.default_rng(seed)
    extent = np.ptp(xyz, axis=0).max()
    voxel = extent / 20
    while True:
        keys = np.floor((xyz - xyz.min(0)) / voxel).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        if len(first) >= n or voxel < 1e-4:
            break
        voxel *= 0.8
    pick = first if len(first) >= n else np.arange(len(xyz))
    pick = rng.choice(pick, size=min(n, len(pick)), replace=False)
    return xyz[pick], rgb[pick]


def build_scene(n: int, seed: int = 0):
    """Gaussian parameters (torch, float32) on the room's surfaces and a camera looking into it from above."""
    import torch
    from scipy.spatial import cKDTree

    from pointgs_stages.io.ply import rgb_to_sh_dc
    from pointgs_stages.splat import Camera
    from pointgs_stages.splat.sh import SH_C0

    xyz, rgb, source = load_room_points(seed)
    xyz, rgb = voxel_downsample(xyz, rgb, n, seed)
    distance, _ = cKDTree(xyz).query(xyz, k=4)
    spacing = np.sqrt(np.mean(distance[:, 1:] ** 2, axis=1)).clip(1e-4, None)
    rng = np.random.default_rng(seed)
    opacity = rng.uniform(0.1, 0.9, len(xyz))
    means = torch.tensor(xyz, dtype=torch.float32)
    quats = torch.tensor(rng.normal(size=(len(xyz), 4)), dtype=torch.float32)
    log_scales = torch.tensor(np.log(spacing)[:, None].repeat(3, 1), dtype=torch.float32)
    opacity_logits = torch.tensor(np.log(opacity / (1 - opacity)), dtype=torch.float32)
    colors = torch.tensor(rgb_to_sh_dc(rgb) * SH_C0 + 0.5, dtype=torch.float32)

    centre = (xyz.min(0) + xyz.max(0)) / 2
    extent = np.ptp(xyz, axis=0)
    eye = centre + np.array([-0.45 * extent[0], -0.45 * extent[1], 0.5 * extent[2] + 0.45 * extent.max()])
    forward = (centre - eye) / np.linalg.norm(centre - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    w2c = np.eye(4)
    w2c[:3, :3] = np.stack([right, down, forward])
    w2c[:3, 3] = -w2c[:3, :3] @ eye

    def camera(size: int) -> Camera:
        k = np.array([[0.9 * size, 0, size / 2], [0, 0.9 * size, size / 2], [0, 0, 1]])
        return Camera(torch.tensor(w2c, dtype=torch.float32), torch.tensor(k, dtype=torch.float32), size, size)

    return (means, quats, log_scales, opacity_logits, colors), camera, source


def measure(step, min_seconds: float, min_iterations: int, warmup: int = 2) -> tuple[float, float, float]:
    """Per call of ``step`` after ``warmup`` calls: median wall seconds, median process CPU seconds (summed over
    threads) and mean wall seconds.

    The table leads with medians, as pytest-benchmark does: on a shared 2-core VM single calls stall now and then (a
    neighbour's burst, steal time). The mean, what a long run's throughput sees, is printed beside it.
    """
    for _ in range(warmup):
        step()
    walls, cpus = [], []
    start = time.perf_counter()
    while len(walls) < min_iterations or time.perf_counter() - start < min_seconds:
        with timed() as t:
            step()
        walls.append(t.wall)
        cpus.append(t.cpu)
    return float(np.median(walls)), float(np.median(cpus)), float(np.mean(walls))


def main(argv=None) -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--threads", type=int, default=2, help="numba threads (the rasteriser kernels)")
    parser.add_argument(
        "--torch-threads", type=int, default=1,
        help="torch intra-op threads (projection; its [N]-sized ops gain little from threads, and idle OpenMP "
        "workers spin, which inflates CPU time)",
    )  # fmt: skip
    parser.add_argument("--min-seconds", type=float, default=3.0, help="time each cell at least this long")
    parser.add_argument("--skip-reference", action="store_true", help="cpu rows only")
    args = parser.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    import pointgs_stages  # noqa: F401  (first, as in a stage's process: it sets the OpenMP wait policy)
    import numba
    import torch

    from pointgs_stages.splat import project_gaussians, rasterize

    torch.set_num_threads(args.torch_threads)
    numba.set_num_threads(args.threads)

    cases = [  # (image size, Gaussians, channels, backends)
        (128, 30_000, 3, ("reference", "cpu")),
        (128, 30_000, 32, ("reference", "cpu")),
        (256, 100_000, 3, ("cpu",)),
        (256, 100_000, 32, ("cpu",)),
    ]
    scenes = {}
    rows = []
    for size, n, channels, backends in cases:
        if n not in scenes:
            scenes[n] = build_scene(n)
        (means, quats, log_scales, opacity_logits, rgb), camera_of, source = scenes[n]
        camera = camera_of(size)
        features = rgb if channels == 3 else torch.rand(n, channels, generator=torch.Generator().manual_seed(1))
        params = [t.clone().requires_grad_() for t in (means, quats, log_scales, opacity_logits, features)]

        def forward(backend, params=params, camera=camera):
            m, q, s, o, f = params
            projected = project_gaussians(m, q, s, camera, backend=backend)
            return rasterize(projected, torch.sigmoid(o), f, camera, backend=backend)

        for backend in backends:
            if backend == "reference" and args.skip_reference:
                continue
            with torch.no_grad():
                raster = forward(backend)
                slow = backend == "reference"
                fwd, fwd_cpu, _ = measure(lambda: forward(backend), 0 if slow else args.min_seconds, 2 if slow else 5, 1)

            def train_step(backend=backend):
                out = forward(backend)
                loss = out.color.square().mean() + out.depth.mean() + out.alpha.mean()
                torch.autograd.grad(loss, params)

            both, both_cpu, both_mean = measure(train_step, 0 if slow else args.min_seconds, 2 if slow else 20, 1 if slow else 2)
            rows.append(
                dict(size=size, n=n, channels=channels, backend=backend, fwd=fwd, both=both, both_mean=both_mean, fwd_cpu=fwd_cpu,
                     both_cpu=both_cpu,
                     visited=raster.n_visited / (size * size), coverage=float(raster.alpha.mean()))
            )  # fmt: skip
            print(f"  measured {size}x{size} N={n} D={channels} {backend}: fwd {fwd * 1e3:.1f} ms, "
                  f"fwd+bwd {both * 1e3:.1f} ms (CPU {fwd_cpu * 1e3:.1f} / {both_cpu * 1e3:.1f} ms)", file=sys.stderr, flush=True)  # fmt: skip

    def find(size, n, channels, backend):
        return next((r for r in rows if (r["size"], r["n"], r["channels"], r["backend"]) == (size, n, channels, backend)), None)

    load = machine()["load_average"]
    lines = [f"\nRasterizer benchmark: {scenes[30_000][2]}; {args.threads} numba threads, {args.torch_threads} torch threads, {os.cpu_count()} cores visible, "
          f"load average {load:.1f} at the end. Median times per image; 'CPU' = process CPU time summed over threads "
          f"(what an idle machine's threads would spend), it/s from wall time."]  # fmt: skip
    header = ("| image | Gaussians | D | backend | fwd ms | fwd CPU ms | fwd+bwd ms | fwd+bwd CPU ms | fwd+bwd it/s (median / mean) "
              "| vs reference (wall / CPU) | vs D=3 (wall / CPU) | pairs/pixel | mean alpha |")
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    for r in rows:
        ref = find(r["size"], r["n"], r["channels"], "reference")
        rgb_row = find(r["size"], r["n"], 3, r["backend"])
        speedup = ""
        if ref is not None and r["backend"] != "reference":
            speedup = f"{ref['both'] / r['both']:.0f}x / {ref['both_cpu'] / r['both_cpu']:.0f}x"
        vs_rgb = ""
        if r["channels"] != 3 and rgb_row is not None:
            vs_rgb = f"{r['both'] / rgb_row['both']:.2f}x / {r['both_cpu'] / rgb_row['both_cpu']:.2f}x"
        lines.append(f"| {r['size']}x{r['size']} | {r['n']:,} | {r['channels']} | {r['backend']} | {r['fwd'] * 1e3:.1f} | "
              f"{r['fwd_cpu'] * 1e3:.1f} | {r['both'] * 1e3:.1f} | {r['both_cpu'] * 1e3:.1f} | {1 / r['both']:.1f} / {1 / r['both_mean']:.1f} | "
              f"{speedup} | {vs_rgb} | {r['visited']:.1f} | {r['coverage']:.2f} |")  # fmt: skip
    result = {"scene": scenes[30_000][2], "threads": args.threads, "torch_threads": args.torch_threads,
              "machine": machine(), "rows": rows}  # fmt: skip
    return emit(args, result, "\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
