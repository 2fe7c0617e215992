"""Session fixtures for tests/test_slurm.py: a real single-node Slurm and the tiny DAG submitted to it.

Needs Debian's slurmctld, slurmd, slurm-client and munge (`.ci/run` installs them where it can). The cluster is our
own munged, slurmctld and slurmd (no systemd), with their own sockets, ports and state under a temporary folder,
stopped by pid. Where Slurm is not installed the fixtures skip (with the reason) the test that uses them.

The configuration goes to the standard /etc/slurm/slurm.conf (and is removed afterwards): inside each job the
slurm-jobstep executor strips every SLURM_* variable, SLURM_CONF included, before its nested `srun`, which then reads
the default path as on any real cluster. The fixtures skip rather than touch an existing /etc/slurm/slurm.conf.

Why a session fixture started early (conftest's `_slurm_run_in_background`): the Slurm run is a chain of ~15 jobs,
each a fresh Python (the jobstep's snakemake, then the stage) on one core, so it takes minutes of mostly
single-core work. Started with the session, it runs beside the rest of the suite (and beside the local `tiny_run`
it is compared with) on the machine's other core instead of after them; test_slurm.py, which conftest sorts to the
end of the session, waits for it and checks it.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from conftest import REPO, TINY_TARGETS, snakemake_command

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


def cluster_profile(root: Path) -> Path:
    """The shipped slurm profile with its placeholders filled in for the test cluster."""
    with open(SHIPPED_PROFILE) as fh:
        profile = yaml.safe_load(fh)
    assert profile["executor"] == "slurm" and profile["slurm-status-command"] == "squeue"
    assert "slurm_account" in profile["default-resources"], "the profile should show where the account goes"
    assert "cpus_per_task" not in profile["default-resources"], "cpus_per_task would override every rule's threads"
    # no accounting here, so no account either
    profile["default-resources"] = {"slurm_partition": "debug", "mem_mb": 3000, "runtime": 30}
    for rule, resources in profile["set-resources"].items():
        assert resources["gpu"] == 1, f"{rule} should ask for a GPU"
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
            process.terminate()
            try:
                process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
