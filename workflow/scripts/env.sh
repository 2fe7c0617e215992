#!/usr/bin/env bash
# Runs a command inside the project's Python environment, creating or updating it first when needed:
#   bash workflow/scripts/env.sh snakemake -j2        # the main job
#   bash workflow/scripts/env.sh pytest               # the tests
# The environment is .venv (override with POINTGS_VENV), installed from the hash-checked environment.lock plus the
# project itself, editable. It is rebuilt when environment.lock changes.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
venv=$(realpath -m "${POINTGS_VENV:-.venv}")
stamp="$venv/.environment.lock.sha256"
want=$(sha256sum environment.lock | cut -d' ' -f1)

if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] || ! "$venv/bin/python" -c "import pointgs_stages" 2>/dev/null; then
    # open3d's wheel links libusb-1.0; a bare Debian lacks it (ImportError: libusb-1.0.so.0).
    # (no grep -q: with pipefail, an early exit of grep fails the pipeline)
    if ! ldconfig -p 2>/dev/null | grep "libusb-1.0.so.0" >/dev/null; then
        sudo=""; [ "$(id -u)" = 0 ] || sudo="sudo"
        echo "env.sh: installing libusb-1.0-0 (needed by open3d)" >&2
        $sudo apt-get update -qq && $sudo apt-get install -y -qq libusb-1.0-0 >/dev/null
    fi
    echo "env.sh: creating $venv from environment.lock" >&2
    python3 -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade "pip>=24"
    "$venv/bin/python" -m pip install -q --require-hashes --no-deps -r environment.lock
    "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation -e .
    "$venv/bin/python" -c "import open3d, torch, pointgs_stages" >/dev/null
    echo "$want" > "$stamp"
fi
# three.js for the viewer page (pointgs_stages.report.viewer): npm ci of workflow/envs/viewer/package-lock.json
# (integrity-checked) into the environment, again whenever that lockfile changes. Without npm only the viewer
# target fails, naming what is missing; everything else runs.
assets="$venv/share/pointgs-viewer"
if ! cmp -s workflow/envs/viewer/package-lock.json "$assets/package-lock.json" 2>/dev/null; then
    if command -v npm >/dev/null 2>&1; then
        mkdir -p "$assets" && cp workflow/envs/viewer/package.json "$assets/" \
            && cp workflow/envs/viewer/package-lock.json "$assets/package-lock.json.new" \
            && mv "$assets/package-lock.json.new" "$assets/package-lock.json" \
            && (cd "$assets" && npm ci --ignore-scripts --no-audit --no-fund --loglevel=error >/dev/null) \
            || { rm -f "$assets/package-lock.json"; echo "env.sh: npm ci of the viewer's three.js failed" >&2; }
    else
        echo "env.sh: npm not found: results/<ds>/viewer.done needs it for three.js (apt-get install npm)" >&2
    fi
fi
# Every stage job is a new Python process importing 20-40 of the package's modules. pip byte-compiles what it
# installs, but not an editable install, and where PYTHONDONTWRITEBYTECODE is set (our CI image sets it) Python
# never writes the .pyc itself: each job would compile those sources again at its start. compileall rewrites only
# stale files (measured: docs/PERFORMANCE.md, Where the time goes).
"$venv/bin/python" -m compileall -q src/pointgs_stages >/dev/null \
    || echo "env.sh: could not byte-compile src/pointgs_stages" >&2
export PATH="$venv/bin:$PATH" VIRTUAL_ENV="$venv"
exec "$@"
