"""Shared fixtures: the real data beside the repository, the workflow runner, and the Slurm run started early."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest

from helpers import (
    DAEMONS,
    GRES_CONF,
    MUNGE_KEY,
    SHARED_DATA,
    SLURM_CONF,
    TINY_TARGETS,
    SlurmRun,
    cluster_profile,
    free_port,
    run_snakemake,
    snakemake_command,
    stop,
    wait_for,
)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (a real partial S3DIS room, a real trained 3D-GS PLY); skips the test when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is absent (a fresh clone has no shared data)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """The whole tiny DAG (PointGS and the baseline), run locally once per session."""
    workdir = tmp_path_factory.mktemp("tiny_run")
    run_snakemake(workdir, "-j2", *TINY_TARGETS)
    return workdir


# ------------------------------------------------------------------ the Slurm test cluster
# Session fixtures for tests/test_slurm.py: a real single-node Slurm and the tiny DAG submitted to it.
#
# Needs Debian's slurmctld, slurmd, slurm-client and munge (`.ci/run` installs them where it can). The cluster is our
# own munged, slurmctld and slurmd (no systemd), with their own sockets, ports and state under a temporary folder,
# stopped by pid. Where Slurm is not installed the fixtures skip (with the reason) the test that uses them.
#
# The configuration goes to the standard /etc/slurm/slurm.conf (and is removed afterwards): inside each job the
# slurm-jobstep executor strips every SLURM_* variable, SLURM_CONF included, before its nested `srun`, which then reads
# the default path as on any real cluster. The fixtures skip rather than touch an existing /etc/slurm/slurm.conf.
#
# Why a session fixture started early (`_slurm_run_in_background`, below): the Slurm run is a chain of ~15 jobs,
# each a fresh Python (the jobstep's snakemake, then the stage) on one core, so it takes minutes of mostly
# single-core work. Started with the session, it runs beside the rest of the suite (and beside the local `tiny_run`
# it is compared with) on the machine's other core instead of after them; test_slurm.py, which conftest sorts to the
# end of the session, waits for it and checks it.


@pytest.fixture(scope="session")
def slurm_cluster():
    """A single-node Slurm (2 CPUs, one schedulable GPU) that lives for the session; yields its environment."""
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
    # MinJobAge: the controller keeps finished jobs this long; the Slurm test reads them with scontrol once the rest
    # of the suite is done, which may be well after the first job ended (and the plugin's squeue polling needs it)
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
SlurmctldPort={free_port()}
SlurmdPort={free_port()}
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MpiDefault=none
MinJobAge=3600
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
        wait_for(munge_socket.exists, 20, "munged", logs)
        procs.append(subprocess.Popen(["slurmctld", "-D", "-f", str(conf)], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.STDOUT))  # fmt: skip
        procs.append(subprocess.Popen(["slurmd", "-D", "-f", str(conf)], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.STDOUT))  # fmt: skip

        def node_idle():
            out = subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True, text=True)
            return out.returncode == 0 and out.stdout.strip() == "idle"

        wait_for(node_idle, 60, "the Slurm node to become idle", logs)
        yield {"env": env, "root": root}
    finally:
        stop(reversed(procs), timeout=20)
        SLURM_CONF.unlink(missing_ok=True)
        GRES_CONF.unlink(missing_ok=True)
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def slurm_run(slurm_cluster, tmp_path_factory):
    """Starts the tiny DAG through the test profile on `slurm_cluster` and returns at once (a `SlurmRun`)."""
    profile = cluster_profile(slurm_cluster["root"])
    workdir = tmp_path_factory.mktemp("slurm_run")
    cmd, env = snakemake_command(workdir, "--profile", str(profile), *TINY_TARGETS, env=slurm_cluster["env"])
    stdout, stderr = workdir / "snakemake.stdout", workdir / "snakemake.stderr"
    with open(stdout, "w") as out, open(stderr, "w") as err:
        process = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, env=env)
    run = SlurmRun(slurm_cluster, workdir, process, stdout, stderr)
    try:
        yield run
    finally:
        if process.poll() is None:
            # the session ended early (-x, Ctrl-C): snakemake cancels its Slurm jobs on SIGTERM
            stop([process], timeout=60)


def pytest_collection_modifyitems(config, items):
    """Slurm tests go last, so the Slurm run (started with the session, below) overlaps every other test."""
    items.sort(key=lambda item: item.get_closest_marker("slurm") is not None)


@pytest.fixture(scope="session", autouse=True)
def _slurm_run_in_background(request):
    """Where the Slurm test is selected, starts its Slurm run with the session, to run beside the other tests.

    The run is mostly one busy core for minutes (see the Slurm fixtures above); started here it overlaps the rest of
    the suite instead of following it. Nothing starts under `-m "not slow"` or any selection without that test. A
    skip or a failure to start is kept by pytest (session fixtures cache their outcome) and raised in the Slurm
    test when it asks for `slurm_run`, not here, where it would hit whichever test happens to come first.
    """
    if any(item.get_closest_marker("slurm") for item in request.session.items):
        try:
            request.getfixturevalue("slurm_run")
        except (Exception, pytest.skip.Exception, pytest.fail.Exception):
            pass
