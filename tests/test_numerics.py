"""The numerics mode (pointgs_stages.numerics): what portable mode pins, what native restores, bad settings."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pointgs_stages import numerics

V3_FLAGS = set(numerics.TARGET_FLAGS) | {"fpu", "sse", "sse2"}


def test_portable_pins_every_library_and_native_restores_the_users_settings(monkeypatch):
    environ = {"OPENBLAS_CORETYPE": "Zen", "NPY_ENABLE_CPU_FEATURES": "AVX2"}
    monkeypatch.setattr(numerics, "_cpu_flags", lambda: V3_FLAGS)
    state = numerics.apply("portable", environ)
    try:
        assert state.mode == "portable" and state.describe() == "portable (x86-64-v3)"
        assert environ["NUMBA_CPU_NAME"] == "haswell" and "-avx512f" in environ["NUMBA_CPU_FEATURES"]
        assert environ["ATEN_CPU_CAPABILITY"] == "avx2" and environ["MKL_CBWR"] == "AVX2"
        assert environ["OPENBLAS_CORETYPE"] == "Haswell" and "NPY_ENABLE_CPU_FEATURES" not in environ
        assert environ["OPENCV_CPU_DISABLE"] == ""  # nothing above the target on this host to name
        assert json.loads(environ[numerics.ENV_SAVED])["OPENBLAS_CORETYPE"] == "Zen"
        # a child asked for native gets the user's values back, and none of the pins
        state = numerics.apply("native", environ)
        assert state.describe() == "native"
        assert environ == {"OPENBLAS_CORETYPE": "Zen", "NPY_ENABLE_CPU_FEATURES": "AVX2", "POINTGS_NUMERICS": "native"}
    finally:
        numerics.apply("portable")


def test_opencv_is_told_only_the_features_the_host_has():
    flags = V3_FLAGS | {"avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl"}
    assert numerics.portable_environment(flags)["OPENCV_CPU_DISABLE"] == "AVX512F,AVX512-COMMON,AVX512-SKX"


def test_a_cpu_without_the_target_falls_back_to_native_and_says_why(monkeypatch):
    environ: dict = {}
    monkeypatch.setattr(numerics, "_cpu_flags", lambda: V3_FLAGS - {"avx2", "fma"})
    try:
        state = numerics.apply("portable", environ)
        assert state.mode == "native" and "avx2, fma" in state.reason and "NUMBA_CPU_NAME" not in environ
    finally:
        monkeypatch.undo()
        numerics.apply("portable")
    assert "aarch64" in numerics.host_support(machine="aarch64")
    assert numerics.host_support(flags=V3_FLAGS, machine="x86_64") == ""


def test_an_unknown_mode_is_refused_naming_the_key():
    with pytest.raises(numerics.NumericsError, match=r"numerics: 'fast' is not one of \['portable', 'native'\]"):
        numerics.check_mode("fast")
    try:
        numerics.apply("fast", {})
        with pytest.raises(numerics.NumericsError, match="POINTGS_NUMERICS"):
            numerics.require()
    finally:
        numerics.apply("portable")


def test_a_stage_refuses_an_unknown_mode_in_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "pointgs_stages.evaluate", "--classes", "c.h5", "--gt", "g.h5", "--metrics", "m.json",
         "--per-scene", "p.json", "--confusion", "c.png"],
        capture_output=True, text=True, cwd=tmp_path, env={"POINTGS_NUMERICS": "fast", "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "error: config key POINTGS_NUMERICS: 'fast' is not one of ['portable', 'native']"
    )


@pytest.mark.skipif(bool(numerics.host_support()), reason="portable numerics unavailable on this CPU")
def test_a_job_computes_on_the_pinned_target_whatever_its_environment_says():
    code = (
        "import pointgs_stages, numba, numpy, torch\n"
        "from numba.core import config\n"
        "from numpy._core._multiarray_umath import __cpu_features__ as f\n"
        "print(config.CPU_NAME, torch.backends.cpu.get_cpu_capability(), f.get('X86_V4', False))\n"
    )
    env = {"PATH": "/usr/bin:/bin", "NUMBA_CPU_NAME": "nehalem", "ATEN_CPU_CAPABILITY": "default",
           "POINTGS_NUMERICS": "portable"}  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.split() == ["haswell", "AVX2", "False"]
    env["POINTGS_NUMERICS"] = "native"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.split()[:2] == ["nehalem", "DEFAULT"]  # native leaves the environment's own settings alone

