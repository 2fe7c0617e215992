"""The tiny DAG submitted through the shipped Slurm profile to a real single-node Slurm, compared with a local run.

Needs Debian's slurmctld, slurmd, slurm-client and munge (`.ci/run` installs them where it can). The test starts its
own munged, slurmctld and slurmd (no systemd), with their own sockets, ports and state under a temporary folder, and
stops them by pid. Skipped, with the reason, where Slurm is not installed; never passed without running.

The configuration goes to the standard /etc/slurm/slurm.conf (and is removed afterwards): inside each job the
slurm-jobstep executor strips every SLURM_* variable, SLURM_CONF included, before its nested `srun`, which then reads
the default path as on any real cluster. The test skips rather than touch an existing /etc/slurm/slurm.conf.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from conftest import REPO, TINY_TARGETS, run_snakemake

pytestmark = [pytest.mark.slurm, pytest.mark.slow]

DAEMONS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "setpriv")
MUNGE_KEY = Path("/etc/munge/munge.key")
SLURM_CONF = Path("/etc/slurm/slurm.conf")
GRES_CONF = Path("/etc/slurm/gres.conf")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(predicate, timeout: float, what: str, log_files=()):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.5)
    logs = "\n".join(f"--- {p}\n{Path(p).read_text()[-3000:]}" for p in log_files if Path(p).exists())
    raise RuntimeError(f"timed out waiting for {what}\n{logs}")


@pytest.fixture(scope="module")
def slurm_cluster():
    """A single-node Slurm (2 CPUs, one schedulable GPU) that lives for this module; yields its environment."""
    missing = [d for d in DAEMONS if shutil.which(d) is None]
    if missing:
        pytest.skip(f"Slurm is not installed ({', '.join(missing)} missing; apt-get install slurmctld slurmd "
                    "slurm-client munge)")  # fmt: skip
    if os.geteuid() != 0:
        pytest.skip("starting slurmd needs root")
    if not MUNGE_KEY.is_file():
        pytest.skip(f"{MUNGE_KEY} is missing (the munge package creates it)")
    if SLURM_CONF.exists() or GRES_CONF.exists():
        pytest.skip(f"{SLURM_CONF} already exists: this machine has a Slurm of its own, left untouched")
    # not under pytest's tmp folder: its parents are mode 0700 and munged (running as user munge) must reach its
    # socket directory and refuses any path it cannot canonicalise
    root = Path(tempfile.mkdtemp(prefix="pointgs-slurm-"))
    root.chmod(0o755)
    for sub in ("state", "spool", "log", "munge"):
        (root / sub).mkdir()
    shutil.chown(root / "munge", "munge", "munge")
    host = socket.gethostname().split(".")[0]
    memory_mb = int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**20 * 0.8)
    munge_socket = root / "munge" / "munge.socket"
    conf = SLURM_CONF
    conf.parent.mkdir(parents=True, exist_ok=True)
    conf.write_text(
        f"""ClusterName=pointgs-test
SlurmctldHost={host}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket={munge_socket}
StateSaveLocation={root}/state
SlurmdSpoolDir={root}/spool
SlurmctldPidFile={root}/slurmctld.pid
SlurmdPidFile={root}/slurmd.pid
SlurmctldLogFile={root}/log/slurmctld.log
SlurmdLogFile={root}/log/slurmd.log
SlurmctldPort={_free_port()}
SlurmdPort={_free_port()}
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MpiDefault=none
MinJobAge=600
ReturnToService=2
GresTypes=gpu
NodeName={host} CPUs={os.cpu_count()} RealMemory={memory_mb} Gres=gpu:1 State=UNKNOWN
PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP
"""
    )
    GRES_CONF.write_text("Name=gpu File=/dev/null\n")
    env = dict(os.environ, SLURM_CONF=str(conf))
    logs = [root / "log" / "munged.log", root / "log" / "slurmctld.log", root / "log" / "slurmd.log"]
    procs = []
    try:
        # setpriv execs munged directly, so the pid we hold is munged's own
        procs.append(subprocess.Popen(
            ["setpriv", "--reuid=munge", "--regid=munge", "--init-groups", "munged", "--foreground",
             f"--socket={munge_socket}", f"--pid-file={root}/munge/munged.pid", f"--log-file={logs[0]}",
             f"--seed-file={root}/munge/munged.seed"],
            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))  # fmt: skip
        _wait(munge_socket.exists, 20, "munged", logs)
        procs.append(subprocess.Popen(["slurmctld", "-D", "-f", str(conf)], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.STDOUT))  # fmt: skip
        procs.append(subprocess.Popen(["slurmd", "-D", "-f", str(conf)], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.STDOUT))  # fmt: skip

        def node_idle():
            out = subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True, text=True)
            return out.returncode == 0 and out.stdout.strip() == "idle"

        _wait(node_idle, 60, "the Slurm node to become idle", logs)
        yield {"env": env, "root": root}
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        SLURM_CONF.unlink(missing_ok=True)
        GRES_CONF.unlink(missing_ok=True)
        shutil.rmtree(root, ignore_errors=True)


def _test_profile(root: Path) -> Path:
    """The shipped slurm profile with its placeholders filled in for the test cluster."""
    with open(REPO / "workflow" / "profiles" / "slurm" / "config.yaml") as fh:
        profile = yaml.safe_load(fh)
    assert profile["executor"] == "slurm" and profile["slurm-status-command"] == "squeue"
    assert "slurm_account" in profile["default-resources"], "the profile should show where the account goes"
    # no accounting here, so no account either
    profile["default-resources"] = {"slurm_partition": "debug", "mem_mb": 3000, "runtime": 30}
    for rule, resources in profile["set-resources"].items():
        assert resources["gpu"] == 1, f"{rule} should ask for a GPU"
        resources["slurm_partition"] = "debug"
    profile["slurm-no-account"] = True
    profile["jobs"] = 4
    profile["latency-wait"] = 10
    profile["retries"] = 0
    # The executor plugin's first status check comes this many seconds after a submission (and after each check
    # that saw a job finish); each check that sees none finish waits 10 s longer than the last. Its default, 40 s,
    # suits hour-long jobs; ours take ~12-20 s (mostly the jobstep's snakemake and the stage's imports), so with 5 s
    # the checks fall at 5, 20, 45 s after a submission and most jobs are seen done at the 20 s check.
    profile["slurm-init-seconds-before-status-checks"] = 5
    folder = root / "profile"
    folder.mkdir()
    (folder / "config.yaml").write_text(yaml.safe_dump(profile))
    return folder


def _h5_arrays(path: Path) -> dict[str, np.ndarray]:
    out = {}
    with h5py.File(path, "r") as fh:
        fh.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def test_tiny_dag_through_slurm_matches_local_run(slurm_cluster, tiny_run, tmp_path):
    profile = _test_profile(slurm_cluster["root"])
    workdir = tmp_path / "slurm_run"
    workdir.mkdir()
    proc = run_snakemake(workdir, "--profile", str(profile), *TINY_TARGETS, env=slurm_cluster["env"],
                         timeout=1500, check=False)  # fmt: skip
    log = slurm_cluster["root"] / "log" / "slurmctld.log"
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}\n{log.read_text()[-3000:]}"
    # jobs really went through Slurm: the controller saw them, GPU stages with a GPU allocated
    jobs = subprocess.run(["scontrol", "show", "job", "-o"], env=slurm_cluster["env"], capture_output=True,
                          text=True, check=True).stdout.splitlines()  # fmt: skip
    assert len(jobs) >= 10, jobs
    assert all("JobState=COMPLETED" in job for job in jobs), [j for j in jobs if "COMPLETED" not in j]
    # the plugin names the rule in the job comment; fit's job must carry the GPU request (gres/gpu) of set-resources
    fit_jobs = [job for job in jobs if "rule_fit" in job]
    assert fit_jobs, jobs
    assert all("gpu" in job.split("Comment=")[0] + job.split("Comment=")[-1].split(" ", 1)[-1] for job in fit_jobs), (
        fit_jobs
    )
    for target in TINY_TARGETS:
        local = json.loads((tiny_run / target).read_text())
        remote = json.loads((workdir / target).read_text())
        for key in ("miou", "oacc", "macc"):
            assert remote[key] == pytest.approx(local[key], abs=1e-6), (target, key)
    for scene in sorted((tiny_run / "results/tiny").glob("Area_*")):
        for name in ("points.h5", "gt.h5", "point_labels.h5"):
            a = _h5_arrays(scene / name)
            b = _h5_arrays(workdir / "results/tiny" / scene.name / name)
            assert a.keys() == b.keys()
            for key in a:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{scene.name}/{name}:{key}")
