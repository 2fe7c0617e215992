"""Builders that several test files use: workflow runs, small scenes, the Slurm test cluster's pieces.

Tests import these (``from helpers import ...``); no test imports another test module. Fixtures are in conftest.py.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from pointgs_stages.io import write_h5

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
TINY_TARGETS = ("results/tiny/miou.json", "results/tiny/baseline/miou.json")



def load_script(relative: str):
    """A script of the repository that is no package module (``bench/dag.py``, ``workflow/scripts/config_doc.py``),
    imported from its path."""
    path = REPO / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ------------------------------------------------------------------ workflow runs


def snakemake_command(workdir: Path, *args: str, env: dict | None = None) -> tuple[list[str], dict]:
    """The command line and environment that run this repository's Snakefile in `workdir` with this interpreter."""
    full_env = dict(os.environ, **(env or {}))
    full_env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + full_env.get("PATH", "")
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(workdir), *args]
    return cmd, full_env


def run_snakemake(workdir: Path, *args: str, check: bool = True, timeout: int = 1200, env: dict | None = None):
    """Runs this repository's Snakefile with the test interpreter's environment in `workdir`."""
    cmd, full_env = snakemake_command(workdir, *args, env=env)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=full_env)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}")
    return proc



def rule_memory_mb() -> dict[str, int]:
    """The MB each rule's jobs ask for on their first attempt (their stage records, pointgs_stages.pipeline.stages,
    which workflow/rules/common.smk hands out as MEM_MB)."""
    from pointgs_stages.pipeline.stages import MEM_MB

    return dict(MEM_MB)


def planned_rules(proc: subprocess.CompletedProcess) -> dict[str, int]:
    """Rule -> job count from a dry run's job-stats table."""
    counts = {}
    text = proc.stdout + proc.stderr
    if "Nothing to be done" in text:
        return counts
    table = text.split("Job stats:", 1)[1]
    for line in table.splitlines()[3:]:
        parts = line.split()
        if len(parts) != 2 or parts[0] == "total":
            if parts and parts[0] == "total":
                break
            continue
        counts[parts[0]] = int(parts[1])
    return counts


# ------------------------------------------------------------------ scenes for the group stage


def box_room(rng: np.random.Generator, shift: float = 0.0, n: int = 1500):
    """Floor, ceiling, two walls and a red table top as separate segments (metres, z up)."""
    parts = []
    def plane(axis, value, lo, hi, colour, count):
        p = rng.uniform(lo, hi, (count, 3))
        p[:, axis] = value
        parts.append((p, np.tile(colour, (count, 1))))
    plane(2, 0.0, [0, 0, 0], [4, 4, 3], [120, 100, 80], n)  # floor
    plane(2, 3.0, [0, 0, 0], [4, 4, 3], [240, 240, 240], n)  # ceiling
    plane(0, 0.0, [0, 0, 0], [4, 4, 3], [200, 200, 180], n)  # wall x
    plane(1, 0.0, [0, 0, 0], [4, 4, 3], [200, 200, 180], n)  # wall y
    plane(2, 0.75, [1.5, 1.5, 0], [2.5, 2.5, 3], [200, 30, 30], n // 3)  # table top
    xyz = np.concatenate([p for p, _ in parts]) + np.array([shift, 0, 0])
    rgb = np.concatenate([c for _, c in parts]).astype(np.uint8)
    segments = np.concatenate([np.full(len(p), i) for i, (p, _) in enumerate(parts)]).astype(np.int32)
    return xyz.astype(np.float32), rgb, segments


def write_segment_scene(tmp_path, name, xyz, rgb, segments, part_offsets=None):
    """A scene's points.h5 and point_labels.h5 (one segment id per point), as ingest and transfer write them;
    ``part_offsets``: the first segment id of each part (transfer's ``parts`` attribute), None for none."""
    points = tmp_path / name / "points.h5"
    labels = tmp_path / name / "point_labels.h5"
    write_h5(points, "ingest", {"xyz": xyz, "rgb": rgb}, attrs={"dataset": "t", "scene": name, "source": "test"})
    attrs = {"n_segments": int(segments.max()) + 1}
    if part_offsets is not None:
        attrs["parts"] = {f"p{i}": {"offset": int(offset)} for i, offset in enumerate(part_offsets)}
    write_h5(labels, "transfer", {"segments": segments}, attrs=attrs)
    return points, labels


def run_group(paths, out, **config):
    """Runs the group stage's CLI on scenes written by :func:`write_segment_scene`; its exit status."""
    from pointgs_stages.group import stage

    argv = []
    for points, _ in paths:
        argv += ["--points", str(points)]
    for _, labels in paths:
        argv += ["--point-labels", str(labels)]
    return stage.main(argv + ["--classes", str(out), "--model", str(out.with_name(out.stem + "_model.h5")),
                              "--config", json.dumps(config)])


# ------------------------------------------------------------------ scenes for align and transfer


ROOM = (6.0, 5.0, 3.0)


def make_room(n_points: int = 60000, seed: int = 0, size: tuple[float, float, float] = ROOM):
    """A labelled room: floor, ceiling, 4 walls, a board hanging 5 cm in front of a wall, 3 boxes (asymmetric).

    Returns:
        ``(xyz [N, 3] f32, labels [N] i32)``, labels 0..9.
    """
    rng = np.random.default_rng(seed)
    w, d, h = size
    e = np.eye(3)
    planes = [(np.zeros(3), w * e[0], d * e[1], 0), (h * e[2], w * e[0], d * e[1], 1),
              (np.zeros(3), w * e[0], h * e[2], 2), (d * e[1], w * e[0], h * e[2], 3),
              (np.zeros(3), d * e[1], h * e[2], 4), (w * e[0], d * e[1], h * e[2], 5),
              (np.array([1.0, d - 0.05, 1.0]), 2.0 * e[0], 1.0 * e[2], 6)]  # fmt: skip
    boxes = [((1.0, 1.0, 0.4), (1.6, 0.9, 0.35)), ((4.2, 3.0, 0.2), (0.6, 1.2, 1.6)), ((3.0, 0.6, 1.2), (0.5, 0.4, 0.3))]
    for label, (low, extent) in enumerate(boxes, start=7):
        low, extent = np.array(low), np.array(extent)
        for axis in range(3):
            a, b = [k for k in range(3) if k != axis]
            for shift in (0.0, extent[axis]):
                planes.append((low + shift * e[axis], extent[a] * e[a], extent[b] * e[b], label))
    areas = np.array([np.linalg.norm(np.cross(u, v)) for _, u, v, _ in planes])
    counts = rng.multinomial(n_points, areas / areas.sum())
    xyz = [o + rng.random((c, 1)) * u + rng.random((c, 1)) * v for (o, u, v, _), c in zip(planes, counts)]
    labels = [np.full(c, label) for (_, _, _, label), c in zip(planes, counts)]
    return np.concatenate(xyz).astype(np.float32), np.concatenate(labels).astype(np.int32)


def write_scene(folder: Path, xyz, part_of_point=None, part_names=("p0",)):
    """points.h5 and parts.h5 of a scene. Returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    rgb = np.full((len(xyz), 3), 128, np.uint8)
    points = write_h5(folder / "points.h5", "ingest", {"xyz": np.asarray(xyz, np.float32), "rgb": rgb},
                      attrs={"dataset": "synthetic", "scene": "room", "source": "test"})  # fmt: skip
    if part_of_point is None:
        part_of_point = np.zeros(len(xyz), np.int16)
    parts = write_h5(folder / "parts.h5", "partition", {"part_of_point": np.asarray(part_of_point, np.int16)},
                     attrs={"parts": [{"name": n, "role": "whole"} for n in part_names]})  # fmt: skip
    return points, parts


def write_labels(path: Path, centres, labels) -> Path:
    """A cluster stage's gaussian_labels.h5 (``xyz``: the Gaussians' means as gaussians.ply holds them)."""
    return write_h5(path, "cluster", {"xyz": np.asarray(centres, np.float32), "labels": np.asarray(labels, np.int32)},
                    attrs={"n_clusters": int(np.max(labels, initial=-1)) + 1, "noise": 0})  # fmt: skip


def make_gaussians(xyz, labels, rng, n_gaussians=20000, noise=0.005, floater_fraction=0.05):
    """Gaussians = noisy subsample of the points + floaters (random labels) in the room's padded box.

    Returns:
        ``(centres [G, 3], labels [G], is_floater [G] bool)``.
    """
    pick = rng.choice(len(xyz), n_gaussians, replace=False)
    centres = xyz[pick] + rng.normal(0, noise, (n_gaussians, 3))
    n_floaters = int(round(floater_fraction * n_gaussians))
    low, high = xyz.min(0) - 0.5, xyz.max(0) + 0.5
    floaters = rng.uniform(low, high, (n_floaters, 3))
    out_labels = np.concatenate([labels[pick], rng.integers(0, labels.max() + 1, n_floaters)]).astype(np.int32)
    is_floater = np.r_[np.zeros(n_gaussians, bool), np.ones(n_floaters, bool)]
    return np.concatenate([centres, floaters]), out_labels, is_floater


def random_similarity(rng, room_size: float = max(ROOM)) -> np.ndarray:
    """Scale 0.2-5 (log-uniform), one of the 24 cube rotations plus up to 10 degrees, translation up to 2 rooms."""
    from pointgs_stages import align

    scale = float(np.exp(rng.uniform(np.log(0.2), np.log(5.0))))
    axis = rng.normal(size=3)
    tilt = align._axis_angle(axis, np.deg2rad(rng.uniform(0, 10)))
    rotation = tilt @ align.cube_rotations()[rng.integers(24)][1]
    translation = rng.uniform(-2 * room_size, 2 * room_size, 3) * scale
    return align.similarity(scale, rotation, translation)


# ------------------------------------------------------------------ ray-cast views for the segment stage


WALL_RGB = (185, 180, 170)
#: Boxes (low corner, high corner, colour) of a small room the segment tests and bench ray-cast.
BOX_ROOM = {
    "wall": ((-2.0, 4.0, 0.0), (2.0, 4.2, 3.0), WALL_RGB),
    "floor": ((-2.0, 0.0, -0.2), (2.0, 4.0, 0.0), (150, 120, 90)),
    # The board lies on the wall's plane (1 mm proud): only its colour separates it.
    "board": ((-1.4, 3.999, 1.3), (-0.3, 4.0, 2.1), (40, 90, 60)),
    "sign": ((0.5, 3.999, 1.6), (0.8, 4.0, 1.9), (200, 40, 40)),
    # The chair has the wall's colour: only depth separates the two.
    "chair": ((0.2, 2.0, 0.0), (1.0, 2.6, 0.9), WALL_RGB),
}


def look_camera(width, height, position=(0.0, 0.0, 1.4), yaw_deg=0.0, pitch_deg=12.0, focal=200.0):
    """OpenCV camera looking along +y (yawed about z, pitched down). Returns (K [3,3], world_to_camera [4,4])."""
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    forward = np.array([np.sin(yaw) * np.cos(pitch), np.cos(yaw) * np.cos(pitch), -np.sin(pitch)])
    right = np.array([np.cos(yaw), -np.sin(yaw), 0.0])
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = rotation
    world_to_camera[:3, 3] = -rotation @ np.asarray(position, float)
    f = focal * width / 256
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    return K, world_to_camera


def raycast(K, world_to_camera, width, height, boxes, seed=0, rgb_noise=4.0, depth_noise=0.002):
    """Renders boxes: dict with rgb [H,W,3] u8, depth [H,W] f32, alpha [H,W] f32, object [H,W] (-1 none)."""
    rotation, translation = world_to_camera[:3, :3], world_to_camera[:3, 3]
    centre = -rotation.T @ translation
    u = np.arange(width) + 0.5
    v = np.arange(height) + 0.5
    x, y = (u[None, :] - K[0, 2]) / K[0, 0], (v[:, None] - K[1, 2]) / K[1, 1]
    rays_cam = np.stack(np.broadcast_arrays(x, y, np.ones((height, width))), axis=-1)
    rays = rays_cam @ rotation  # camera z = 1, so the ray parameter is the camera depth
    nearest = np.full((height, width), np.inf)
    obj = np.full((height, width), -1)
    colour = np.zeros((height, width, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, (lo, hi, rgb) in enumerate(boxes.values()):
            t1 = (np.asarray(lo) - centre) / rays
            t2 = (np.asarray(hi) - centre) / rays
            t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < nearest)
            nearest[hit], obj[hit], colour[hit] = t_near[hit], i, rgb
    rng = np.random.default_rng(seed)
    surface = obj >= 0
    colour = colour + rng.normal(0.0, rgb_noise, colour.shape)
    depth = np.where(surface, nearest * (1 + rng.normal(0.0, depth_noise, nearest.shape)), 0.0)
    return {
        "rgb": np.clip(np.round(colour), 0, 255).astype(np.uint8),
        "depth": depth.astype(np.float32),
        "alpha": surface.astype(np.float32),
        "object": obj,
        "names": list(boxes),
        "K": K.astype(np.float32),
        "world_to_camera": world_to_camera.astype(np.float32),
    }


def write_renders(path: Path, views: list[dict], K=None) -> Path:
    """Writes a renders.h5 (stage "render") from ray-cast views."""
    first = views[0]
    height, width = first["depth"].shape
    write_h5(
        path,
        "render",
        {
            "K": first["K"] if K is None else K,
            "world_to_camera": np.stack([v["world_to_camera"] for v in views]),
            "rgb": np.stack([v["rgb"] for v in views]),
            "depth": np.stack([v["depth"] for v in views]),
            "alpha": np.stack([v["alpha"] for v in views]),
            "contrib": np.zeros((len(views), 1), np.float32),
        },
        attrs={"width": width, "height": height, "n_gaussians": 1},
    )
    return path

# ------------------------------------------------------------------ the Slurm test cluster (fixtures: conftest.py)


DAEMONS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "setpriv")
MUNGE_KEY = Path("/etc/munge/munge.key")
SLURM_CONF = Path("/etc/slurm/slurm.conf")
GRES_CONF = Path("/etc/slurm/gres.conf")
# the Slurm profile the workflow ships
SHIPPED_PROFILE = REPO / "workflow" / "profiles" / "slurm" / "config.yaml"
# The executor plugin's first status check comes this many seconds after a submission (and after each check that
# saw a job finish); each check that sees none finish waits 10 s longer than the last. The plugin's default, 40 s,
# suits hour-long jobs; our jobs take ~12-20 s (mostly the jobstep's snakemake and the stage's imports), so with 5 s
# the checks fall at 5, 20, 45 s after a submission and most jobs are seen done at the 20 s check.
STATUS_CHECK_SECONDS = 5
SLURM_RUN_TIMEOUT = 1500


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, what: str, log_files=()):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.5)
    logs = "\n".join(f"--- {p}\n{Path(p).read_text()[-3000:]}" for p in log_files if Path(p).exists())
    raise RuntimeError(f"timed out waiting for {what}\n{logs}")


def stop(processes, timeout: float) -> None:
    """Asks each process to end (SIGTERM), then waits up to ``timeout`` s for each, killing one that is still up."""
    processes = list(processes)
    for process in processes:
        process.terminate()
    for process in processes:
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def cluster_profile(root: Path) -> Path:
    """The shipped slurm profile with its placeholders filled in for the test cluster."""
    with open(SHIPPED_PROFILE) as fh:
        profile = yaml.safe_load(fh)
    assert profile["executor"] == "slurm" and profile["slurm-status-command"] == "squeue"
    assert "slurm_account" in profile["default-resources"], "the profile should show where the account goes"
    assert "cpus_per_task" not in profile["default-resources"], "cpus_per_task would override every rule's threads"
    # no accounting here, so no account either
    profile["default-resources"] = {"slurm_partition": "debug", "mem_mb": 3000, "runtime": 30}
    for rule in ("fit", "render", "distill"):
        assert profile["set-resources"][rule]["gpu"] == 1, f"{rule} should ask for a GPU"
    for rule, resources in profile["set-resources"].items():
        resources["slurm_partition"] = "debug"
    profile["slurm-no-account"] = True
    profile["jobs"] = 4
    profile["latency-wait"] = 10
    profile["retries"] = 0
    profile["slurm-init-seconds-before-status-checks"] = STATUS_CHECK_SECONDS
    folder = root / "profile"
    folder.mkdir()
    (folder / "config.yaml").write_text(yaml.safe_dump(profile))
    return folder


@dataclass
class SlurmRun:
    """The tiny DAG's snakemake, submitting to `slurm_cluster`, running in the background."""

    cluster: dict
    workdir: Path
    process: subprocess.Popen
    stdout: Path
    stderr: Path

    def wait(self, timeout: float = SLURM_RUN_TIMEOUT) -> subprocess.CompletedProcess:
        """Waits for snakemake to finish; its exit status and output, as `run_snakemake(check=False)` gives them."""
        returncode = self.process.wait(timeout=timeout)
        return subprocess.CompletedProcess(self.process.args, returncode, self.stdout.read_text(),
                                           self.stderr.read_text())  # fmt: skip
