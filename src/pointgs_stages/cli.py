"""The shared command-line entry of every stage, and typed stage configurations.

Every stage module ends with::

    def main(argv=None):
        run_stage("fit", run, FitConfig, inputs=["views"], outputs=["gaussians", "metrics"], argv=argv)

which gives ``python -m pointgs_stages.fit --views V.h5 --gaussians G.ply --metrics M.json --config '{json}'
--log fit.log --threads 2``. ``run`` is called as ``run(config, threads=..., views=Path, gaussians=Path, ...)``.
Logging goes to the log file and stderr with the wall time and peak RSS at the end; a :class:`PointGSError`
(bad input, bad config key) prints one clear line and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import re
import resource
import sys
import time
import typing
from pathlib import Path
from typing import Any, Callable, NoReturn, Sequence, TypeVar

from pointgs_stages import numerics
from pointgs_stages.errors import ConfigError, PointGSError

C = TypeVar("C")
log = logging.getLogger("pointgs")


def config_from_dict(cls: type[C], values: dict[str, Any] | None, where: str) -> C:
    """Builds a (possibly nested) config dataclass from a dict, refusing unknown keys and wrong types.

    Args:
        cls: the dataclass type.
        values: the config section; missing keys take the dataclass defaults.
        where: the section's name in the user's config, used in error messages (``"fit"``).

    Raises:
        ConfigError: naming ``where.key`` for an unknown key or a value of the wrong type.
    """
    values = dict(values or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"unknown config key {where}.{unknown[0]} (known keys of {where}: {sorted(fields)})")
    kwargs = {}
    for name, value in values.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = config_from_dict(hint, value, f"{where}.{name}")
            continue
        kwargs[name] = _coerce(value, hint, f"{where}.{name}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid config section {where}: {exc}") from exc


def _coerce(value: Any, hint: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"config key {key}: {value!r} matches none of {hint}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"config key {key}: {value!r} is not one of {list(args)}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key {key}: expected a list, got {value!r}")
        inner = args[0] if args else Any
        items = [_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value)] if inner is not Any else list(value)
        return tuple(items) if origin is tuple else items
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"config key {key}: expected a mapping, got {value!r}")
        return dict(value)
    if hint is Any:
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {key}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {key}: expected a string, got {value!r}")
        return value
    return value


def config_to_dict(config: Any) -> dict[str, Any]:
    """The config dataclass as a plain JSON-serialisable dict (stored in artifacts' ``params``)."""
    return json.loads(json.dumps(dataclasses.asdict(config), default=str))


def setup_logging(log_path: str | os.PathLike | None) -> None:
    """Logs INFO and above to ``log_path`` (truncated) and to stderr; with a log file, stderr gets warnings only.

    Under Snakemake the log file keeps the whole story while the console shows only what needs attention.
    """
    root = logging.getLogger()
    root.handlers.clear()
    root.setLevel(logging.INFO)
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s", "%H:%M:%S")
    stream = logging.StreamHandler(sys.stderr)
    stream.setFormatter(fmt)
    stream.setLevel(logging.WARNING if log_path else logging.INFO)
    root.addHandler(stream)
    if log_path:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        fileh = logging.FileHandler(log_path, mode="w")
        fileh.setFormatter(fmt)
        root.addHandler(fileh)


def process_cpu_s() -> float:
    """User + system CPU seconds of this process so far, all its threads, start-up and imports included (what a
    stage job costs the machine; Snakemake's benchmark ``cpu_time`` samples the job now and then and misses most of
    a multi-threaded job's phases)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def set_threads(threads: int) -> None:
    """Caps torch, numba and BLAS threads to what the scheduler gave this job, without importing torch or numba.

    A stage that uses neither (ingest, partition, cluster, transfer, evaluate, the reports) should not pay for their
    import, torch's above all (docs/PERFORMANCE.md, "Figures behind the code"), in every one of its jobs. Where a
    library is already imported (the stage's module imports it, or tests run several stages in one process) its
    thread count is set directly; where it is not, its environment variable is, which it reads when imported.
    """
    threads = max(1, int(threads))
    torch = sys.modules.get("torch")
    numba = sys.modules.get("numba")
    # BLAS pools read these when they start; without torch loaded they also fix torch's intra-op threads
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        if torch is None:
            os.environ[var] = str(threads)
        else:
            os.environ.setdefault(var, str(threads))
    if torch is not None:
        torch.set_num_threads(threads)
    if numba is not None:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    else:
        # read once, when numba starts its pool; never changed after (numba refuses a change once launched)
        os.environ["NUMBA_NUM_THREADS"] = str(threads)


def run_stage(
    stage: str,
    run: Callable[..., Any],
    config_cls: type,
    inputs: Sequence[str],
    outputs: Sequence[str],
    argv: Sequence[str] | None = None,
    optional_inputs: Sequence[str] = (),
    options: Sequence[str] = (),
    multi: Sequence[str] = (),
) -> int:
    """Parses the stage's command line, runs it with logging and timing, and turns user errors into one line.

    Args:
        stage: the stage name, also the config section name used in messages.
        run: ``run(config, threads=int, **paths)``; each input/output name becomes a ``Path`` keyword (a list of
            paths for names in ``multi``, e.g. ``--points a.h5 --points b.h5`` for multi-scene stages).
        config_cls: the stage's config dataclass.
        inputs: required input names (``--<name> PATH``).
        outputs: output names (``--<name> PATH``).
        argv: command line without the program name (default ``sys.argv[1:]``).
        optional_inputs: input names that may be omitted (passed as None).
        multi: input/output names that may be given several times; always passed as a list of paths.
        options: plain string arguments that are not files (``--part p0``), passed as str keywords (required).

    Returns:
        The exit status (0, or 2 on a user error). ``main`` functions pass it to ``sys.exit``.
    """
    parser = argparse.ArgumentParser(prog=f"python -m pointgs_stages.{stage}", description=run.__doc__)
    for name in list(inputs) + list(outputs) + list(optional_inputs):
        flag = "--" + name.replace("_", "-")
        required = name not in optional_inputs
        if name in multi:  # `--points a.h5 b.h5` and `--points a.h5 --points b.h5` alike
            parser.add_argument(flag, dest=name, action="extend", nargs="+", required=required, type=Path)
        else:
            parser.add_argument(flag, dest=name, action="append", required=required, type=Path)
    for name in options:
        parser.add_argument("--" + name.replace("_", "-"), dest=name, required=True)
    parser.add_argument("--config", default="{}", help="the stage's config section as JSON")
    parser.add_argument("--log", default=None, help="log file")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    setup_logging(args.log)
    set_threads(args.threads)
    start = time.perf_counter()
    try:
        log_numerics()
        try:
            raw = json.loads(args.config)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"--config of stage {stage} is not valid JSON: {exc}") from exc
        config = config_from_dict(config_cls, raw, stage)
        paths = {}
        for name in list(inputs) + list(outputs) + list(optional_inputs):
            value = getattr(args, name)
            if name in multi:
                paths[name] = list(value or [])
            elif value is not None and len(value) > 1:
                raise ConfigError(f"--{name.replace('_', '-')} given {len(value)} times; stage {stage} takes one")
            else:
                paths[name] = None if value is None else value[0]
        for name in options:
            paths[name] = getattr(args, name)
        log.info("stage %s starting: %s", stage, json.dumps(config_to_dict(config), sort_keys=True))
        run(config, threads=args.threads, **paths)
    except PointGSError as exc:
        log.error("stage %s failed: %s", stage, exc)
        print(f"error: {exc}", file=sys.stderr)
        return 2
    log.info(DONE_LINE, stage, time.perf_counter() - start, process_cpu_s(), peak_rss_mb())
    return 0


def log_numerics() -> None:
    """Logs the numerics mode this process computes in, and why where it is not the one asked for.

    Raises:
        ConfigError: for an unknown ``POINTGS_NUMERICS`` (the workflow's ``numerics`` key).
    """
    try:
        state = numerics.require()
    except numerics.NumericsError as exc:
        raise ConfigError(str(exc)) from exc
    log.info("numerics: %s", state.describe())
    if state.reason:
        log.warning("numerics: portable asked, running native: %s", state.reason)
    if state.late:
        log.warning("numerics: %s loaded before pointgs_stages; this process keeps the host's dispatch for them",
                    ", ".join(state.late))


#: The last line of a stage's log when it succeeded; :func:`logged_usage` reads it back.
DONE_LINE = "stage %s done in %.1f s, process CPU %.1f s, peak RSS %.0f MiB"
_DONE_PATTERN = re.compile(r"stage \S+ done in [0-9.]+ s, process CPU ([0-9.]+) s, peak RSS ([0-9.]+) MiB")


def logged_usage(log_path: str | os.PathLike) -> tuple[float, float] | None:
    """``(process CPU-s, peak RSS MiB)`` that a finished stage's log states on its last lines (``DONE_LINE``), or
    None (no such log or line). ``bench/dag.py`` sums and takes the most of these per rule: Snakemake's benchmark
    ``cpu_time`` and ``max_rss`` only sample a job (every ``BENCHMARK_SAMPLE_S`` seconds,
    ``pointgs_stages.pipeline.snakemake_patches``).
    """
    try:
        lines = Path(log_path).read_text().splitlines()
    except OSError:
        return None
    for line in reversed(lines[-5:]):
        match = _DONE_PATTERN.search(line)
        if match:
            return float(match.group(1)), float(match.group(2))
    return None


def exit_process(status: int) -> NoReturn:
    """Ends a stage's process with ``status`` once its outputs are in place, skipping the interpreter's teardown.

    Tearing down a process that loaded torch and numba (freeing every module, running their finalisers) costs CPU
    after the work is done, in every such job of a part (docs/PERFORMANCE.md, "Figures behind the code"). Every
    output was written to a temporary name and renamed and every file closed before ``main`` returned; what is left
    is flushing the log handlers and the standard streams. For the stages' ``__main__`` only: in-process callers
    (tests) use ``main``. Under a profiler or tracer (``python -m cProfile -m pointgs_stages.fit``, coverage) the
    process exits the ordinary way, so that they can write their results at exit.
    """
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(status)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


class Progress:
    """Periodic progress lines for long loops (every ``every_s`` seconds and at the end)."""

    def __init__(self, total: int, what: str, every_s: float = 10.0):
        self.total, self.what, self.every_s = total, what, every_s
        self.start = self.last = time.perf_counter()

    def update(self, done: int, extra: str = "") -> None:
        now = time.perf_counter()
        if now - self.last >= self.every_s or done >= self.total:
            self.last = now
            rate = done / max(now - self.start, 1e-9)
            log.info("%s %d/%d (%.1f/s) %s", self.what, done, self.total, rate, extra)
