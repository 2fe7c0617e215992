"""Machine-speed probe: the pipeline's own hot kernels on fixed inputs, one thread, so that CPU-s can be compared.

The 2-core VMs this project is measured on change speed between sessions and within one: the same distill job on
the same inputs took 34 CPU-s and, ten minutes later with nothing else running, 54 CPU-s. A CPU-s figure without
the machine's speed at the time cannot say whether a change helped, so ``bench/dag.py`` runs this probe before and
after a cold run and prints the speed beside its table. The probe times, on one thread (a part job's setting):

- ``fit step``: the cpu backend's projection, rasterisation and backward of 40,000 Gaussians at 256x256 (a fit
  iteration of a ScanNet-sized part; ``bench/rasterizer.py``'s synthetic box room, the same on every machine);
- ``pair block``: distill's ``PairLoss`` forward and backward for 10 scales x 250 pixels x 32 channels (random
  masks and features, fixed seed), the matmuls and the fused pair kernels;
- ``row update``: distill's lazy Adam on 15,000 random rows of a 56,000 x 32 table (the memory-bound part).

Each is the median of repeated calls after warm-up. ``speed`` is the geometric mean over the three of reference
time / measured time: 1.00 is this project's 2-core VM as measured on 2026-12-22 (``REFERENCE_MS``), 1.25 a
machine that does the same work in 80 % of the time. CPU-s at the reference speed = measured CPU-s x speed.

    .venv/bin/python bench/probe.py          # a table
    .venv/bin/python bench/probe.py --json   # one JSON line (what bench/dag.py reads)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

# median ms per call on the reference machine (2-core AMD EPYC KVM guest, 2026-12-22), the unit of ``speed``
REFERENCE_MS = {"fit step": 95.0, "pair block": 3.0, "row update": 2.4}


def _fit_step():
    import torch

    from pointgs_stages.splat import project_gaussians, rasterize
    from rasterizer import build_scene

    (means, quats, log_scales, opacity_logits, rgb), camera_of, _ = build_scene(40_000, synthetic=True)
    camera = camera_of(256)
    params = [t.clone().requires_grad_() for t in (means, quats, log_scales, opacity_logits, rgb)]

    def step():
        m, q, s, o, f = params
        out = rasterize(project_gaussians(m, q, s, camera, backend="cpu"), torch.sigmoid(o), f, camera, backend="cpu")
        torch.autograd.grad(out.color.square().mean() + out.depth.mean() + out.alpha.mean(), params)

    return step


def _pair_block():
    import torch

    from pointgs_stages.distill.config import DistillConfig
    from pointgs_stages.distill.pair_loss import PairLoss, _Buffers

    rng = np.random.default_rng(0)
    n_scales, n_pixels, n_masks, dim = 10, 250, 40, 32
    member = rng.random((n_masks, n_pixels)) < 0.15
    thresholds = np.sort(rng.integers(0, n_masks + 1, n_scales))
    mean_area = rng.uniform(100, 20_000, n_pixels)
    features = torch.randn(n_scales, n_pixels, dim, generator=torch.Generator().manual_seed(0))
    gated = torch.nn.functional.normalize(features, dim=-1).requires_grad_(True)
    draw = rng.random((n_pixels, n_pixels), dtype=np.float32)
    config, buffers = DistillConfig(), _Buffers()

    def step():
        PairLoss.apply(gated, member, thresholds, mean_area, draw, config, buffers).backward()

    return step


def _row_update():
    import torch

    from pointgs_stages.distill.sparse_rows import LazyAdam

    rng = np.random.default_rng(0)
    table = torch.from_numpy(rng.normal(size=(56_000, 32)).astype(np.float32))
    optimiser = LazyAdam(table, 0.0025)
    rows = torch.from_numpy(np.sort(rng.choice(56_000, 15_000, replace=False)))
    grad = torch.from_numpy(rng.normal(size=(15_000, 32)).astype(np.float32))

    def step():
        optimiser.step(rows, grad)

    return step


PROBES = {"fit step": (_fit_step, 30), "pair block": (_pair_block, 200), "row update": (_row_update, 300)}


def run_probe() -> dict[str, float]:
    """Median ms per call of each probe and the speed against the reference; runs on one thread."""
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    import pointgs_stages  # noqa: F401  (first, as in a stage's process: it sets the OpenMP wait policy)
    from pointgs_stages.cli import set_threads

    from rasterizer import measure

    set_threads(1)
    result = {}
    for name, (make, calls) in PROBES.items():
        step = make()
        wall, _, _ = measure(step, 0.0, calls, warmup=3)
        result[name] = wall * 1e3
    result["speed"] = math.exp(np.mean([math.log(REFERENCE_MS[name] / result[name]) for name in PROBES]))
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON line")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    result = run_probe()
    if args.json:
        print(json.dumps(result))
        return 0
    print("| probe | ms per call (median) | reference ms | speed |")
    print("|---|---|---|---|")
    for name in PROBES:
        print(f"| {name} | {result[name]:.2f} | {REFERENCE_MS[name]:.2f} | {REFERENCE_MS[name] / result[name]:.2f} |")
    print(f"| all (geometric mean) | | | **{result['speed']:.2f}** |")
    print(f"probe took {time.perf_counter() - start:.1f} s; load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
