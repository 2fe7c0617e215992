"""The numerics mode: which instruction set every numeric library of a job computes with.

The same commit gives other bits on another x86-64 machine when each library picks its kernels for the host CPU:
numba compiles for the host (its vector width decides the order of vectorised sums, and ``contract`` lets LLVM
fuse multiply-adds only where the CPU has FMA), torch's ATen, MKL, oneDNN, OpenBLAS, numpy and OpenCV each
dispatch at run time to their AVX-512, AVX2 or SSE code. ``portable`` mode pins all of them to one target that
every current x86-64 CPU runs, x86-64-v3 (AVX2, FMA, BMI1/2, F16C, MOVBE), through the switches each library
documents. ``native`` leaves them to the host.

Every library reads its switch when it loads (numba when it is imported, numpy and OpenBLAS when numpy is
imported, torch and MKL on their first kernel), so :func:`apply` runs from the package's ``__init__``, before any
stage module imports them: ``python -m pointgs_stages.<stage>``, a test process and Snakemake's own process (whose
jobs inherit the environment) all get it. The mode comes from the ``POINTGS_NUMERICS`` environment variable, which
the workflow sets from the config key ``numerics``; a stage run by hand takes ``portable`` when it is unset.

This module imports nothing numeric: it must run before numpy does.
"""

from __future__ import annotations

import json
import os
import platform
import sys

MODES = ("portable", "native")
DEFAULT_MODE = "portable"
ENV_MODE = "POINTGS_NUMERICS"
#: Holds, while portable mode is applied, the values its pins replaced (JSON, null = unset), so that a child process
#: asked for native mode (a test's Snakemake run under a portable test process) restores the user's own settings.
ENV_SAVED = "POINTGS_NUMERICS_SAVED"
TARGET = "x86-64-v3"

#: /proc/cpuinfo flags of x86-64-v3 (``pni`` is SSE3, ``abm`` LZCNT, ``lahf_lm`` LAHF/SAHF in 64-bit mode).
TARGET_FLAGS = (
    "cx16", "lahf_lm", "popcnt", "pni", "sse4_1", "sse4_2", "ssse3",
    "avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave",
)  # fmt: skip

#: LLVM's names for the same features, given to numba with the CPU model haswell, the first with all of them. Set in
#: full: numba takes the host's features when none are named (so NUMBA_CPU_NAME alone would still compile AVX-512 on a
#: host that has it). LLVM switches off every AVX-512 extension with avx512f, and AMD's own extensions by name.
NUMBA_FEATURES = ",".join(
    ["+64bit", "+cmov", "+cx8", "+fxsr", "+mmx", "+sse", "+sse2", "+cx16", "+sahf", "+popcnt", "+sse3", "+sse4.1",
     "+sse4.2", "+ssse3", "+avx", "+avx2", "+bmi", "+bmi2", "+f16c", "+fma", "+lzcnt", "+movbe", "+xsave",
     "-avx512f", "-fma4", "-xop", "-sse4a", "-tbm"]
)  # fmt: skip

#: numpy's (2.x) dispatch groups above x86-64-v3; numpy ignores those the host lacks.
NUMPY_ABOVE_TARGET = "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL"
#: OpenCV's dispatched features above x86-64-v3 and the cpuinfo flags each needs. OpenCV prints a line for every
#: feature it is asked to disable that the host lacks, so only those the host has are named.
OPENCV_ABOVE_TARGET = {
    "AVX512F": ("avx512f",),
    "AVX512-COMMON": ("avx512f", "avx512cd"),
    "AVX512-SKX": ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl"),
    "AVX512-CLX": ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl", "avx512_vnni"),
    "AVX512-ICL": ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl", "avx512_vnni", "avx512_vbmi2",
                   "avx512_bitalg", "avx512_vpopcntdq", "avx512ifma", "avx512vbmi"),
    "AVX_VNNI": ("avx_vnni",),
}  # fmt: skip


class NumericsError(ValueError):
    """An unknown numerics mode (the message names the key and the known modes)."""


def _cpu_flags() -> set[str] | None:
    """The host CPU's feature flags from /proc/cpuinfo, or None where there is no such file (not Linux)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        return None
    return set()


def portable_environment(flags: set[str]) -> dict[str, str | None]:
    """The variables that pin every numeric library to x86-64-v3 on a host with cpuinfo ``flags``.

    Every switch that changes which code a library runs is set, or unset (None), whatever the caller's environment
    held: a setting left to the environment would let a user's or a machine's own value change the bits.

    Args:
        flags: the host's /proc/cpuinfo flags (decides which OpenCV features are named; nothing else depends on it).
    """
    opencv = [name for name, needs in OPENCV_ABOVE_TARGET.items() if all(flag in flags for flag in needs)]
    return {
        # numba (LLVM): one target at numba's default optimisation, and no Intel SVML, whose vector maths dispatches
        # per CPU at run time
        "NUMBA_CPU_NAME": "haswell",
        "NUMBA_CPU_FEATURES": NUMBA_FEATURES,
        "NUMBA_DISABLE_INTEL_SVML": "1",
        "NUMBA_OPT": "3",
        "NUMBA_LOOP_VECTORIZE": "1",
        "NUMBA_SLP_VECTORIZE": "0",
        "NUMBA_ENABLE_AVX": "1",
        # torch's own vectorised kernels (ATen), MKL's BLAS (conditional numerical reproducibility) and oneDNN
        "ATEN_CPU_CAPABILITY": "avx2",
        "MKL_CBWR": "AVX2",
        "MKL_ENABLE_INSTRUCTIONS": "AVX2",
        "ONEDNN_MAX_CPU_ISA": "AVX2",
        "DNNL_MAX_CPU_ISA": "AVX2",
        # numpy's and scipy's OpenBLAS (DYNAMIC_ARCH builds pick a kernel family per CPU) and numpy's own SIMD
        "OPENBLAS_CORETYPE": "Haswell",
        "NPY_DISABLE_CPU_FEATURES": NUMPY_ABOVE_TARGET,
        "NPY_ENABLE_CPU_FEATURES": None,
        # OpenCV's dispatched kernels (an empty list where the host has nothing above the target) and its Intel IPP
        "OPENCV_CPU_DISABLE": ",".join(opencv),
        "OPENCV_IPP": "avx2",
    }


class State:
    """The mode a process computes in, as :func:`apply` decided it.

    Attributes:
        requested: the mode asked for (``POINTGS_NUMERICS`` or the default).
        mode: the mode in force: ``portable`` or ``native`` (portable asked on a CPU that cannot run it).
        reason: why ``mode`` differs from ``requested`` ("" when it does not).
        error: the message for an unknown requested mode ("" when it is known); :func:`require` raises it.
        pinned: the variables portable mode set (None: removed). {name: value}.
        late: the numeric libraries that were loaded before portable mode was applied (they keep the host's
            dispatch in this process; child processes are pinned).
    """

    def __init__(self) -> None:
        self.requested = DEFAULT_MODE
        self.mode = DEFAULT_MODE
        self.reason = ""
        self.error = ""
        self.pinned: dict[str, str | None] = {}
        self.late: list[str] = []

    def describe(self) -> str:
        """What artifacts record: ``portable (x86-64-v3)`` or ``native`` (no host detail, so that artifacts made
        on two machines in portable mode stay byte-identical)."""
        return f"portable ({TARGET})" if self.mode == "portable" else "native"


STATE = State()


def check_mode(value: object, key: str = "numerics") -> str:
    """The mode named by a config value.

    Raises:
        NumericsError: naming ``key`` when ``value`` is not one of :data:`MODES`.
    """
    if value not in MODES:
        raise NumericsError(f"config key {key}: {value!r} is not one of {list(MODES)}")
    return str(value)


def host_support(flags: set[str] | None = None, machine: str | None = None) -> str:
    """Why this host cannot run portable mode, or "" when it can.

    Args:
        flags: cpuinfo flags (default: this host's).
        machine: ``platform.machine()`` (default: this host's).
    """
    machine = (machine or platform.machine()).lower()
    if machine not in ("x86_64", "amd64"):
        return f"portable numerics is defined for x86-64 and this machine is {machine}"
    flags = _cpu_flags() if flags is None else flags
    if flags is None:
        return "this system has no /proc/cpuinfo to check the CPU against x86-64-v3"
    missing = [flag for flag in TARGET_FLAGS if flag not in flags]
    if missing:
        return f"this CPU lacks {', '.join(missing)} of {TARGET}"
    return ""


def _set(environ, values: dict) -> None:
    """Sets each variable of ``values`` in ``environ``, removing those whose value is None."""
    for name, value in values.items():
        if value is None:
            environ.pop(name, None)
        else:
            environ[name] = str(value)


def apply(requested: str | None = None, environ: dict | None = None) -> State:
    """Pins (portable) or unpins (native) the numeric libraries through ``environ`` and records the mode in
    :data:`STATE`. Safe to call more than once; it must run before numpy, numba and torch load to take effect.

    Args:
        requested: the mode; default ``POINTGS_NUMERICS`` or ``portable``.
        environ: the environment to change (default ``os.environ``).
    """
    environ = os.environ if environ is None else environ
    requested = requested if requested is not None else environ.get(ENV_MODE, DEFAULT_MODE)
    state = STATE
    state.requested, state.error, state.reason, state.pinned = requested, "", "", {}
    try:
        check_mode(requested, ENV_MODE)
    except NumericsError as exc:
        state.error, state.mode = str(exc), "native"
        return state
    try:
        saved = json.loads(environ.get(ENV_SAVED, "{}"))
    except json.JSONDecodeError:
        saved = {}
    # a parent process's pins are undone first: native mode gets the user's own settings back
    _set(environ, saved if isinstance(saved, dict) else {})
    environ.pop(ENV_SAVED, None)
    state.mode = requested
    if requested == "portable":
        state.reason = host_support()
        if state.reason:
            state.mode = "native"
    if state.mode == "portable":
        state.late = [name for name in ("numpy", "numba", "torch", "cv2", "scipy") if name in sys.modules]
        state.pinned = portable_environment(_cpu_flags() or set())
        environ[ENV_SAVED] = json.dumps({name: environ.get(name) for name in state.pinned}, sort_keys=True)
        _set(environ, state.pinned)
    environ[ENV_MODE] = requested
    return state


def require() -> State:
    """The state, for a stage about to compute.

    Raises:
        NumericsError: for an unknown mode.
    """
    if STATE.error:
        raise NumericsError(STATE.error)
    return STATE
