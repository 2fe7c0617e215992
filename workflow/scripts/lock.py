"""Regenerates environment.lock: every package of `pip install .[test,slurm]` pinned with its sha256.

    python3 workflow/scripts/lock.py            # writes environment.lock (takes a minute or two)

pip resolves the project's dependencies (pyproject.toml ranges + workflow/envs/constraints.txt, which pins the CPU
build of torch) in a dry run and reports the exact file it would install for this platform; the lock pins that file
by version and hash, so `pip install --require-hashes -r environment.lock` reproduces the environment exactly.
setuptools is added: the editable install of the project itself builds without isolation.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        subprocess.run(
            [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet", "--report",
             str(report), "-c", str(REPO / "workflow/envs/constraints.txt"), f"{REPO}[test,slurm]", "setuptools"],
            check=True,
        )  # fmt: skip
        installs = json.loads(report.read_text())["install"]
    lines = [
        "# Exact environment of the PointGS workflow (Linux x86_64, CPython 3.11), hash-checked.",
        "# Install: pip install --require-hashes --no-deps -r environment.lock && pip install --no-deps -e .",
        "# Regenerate: python3 workflow/scripts/lock.py  (reads pyproject.toml and workflow/envs/constraints.txt)",
    ]
    for item in sorted(installs, key=lambda i: i["metadata"]["name"].lower()):
        meta, info = item["metadata"], item["download_info"]
        if info["url"].startswith("file://") and "archive_info" not in info:
            continue  # the project itself (installed editable on top)
        digest = info["archive_info"].get("hashes", {}).get("sha256") or info["archive_info"]["hash"].split("=")[1]
        lines.append(f"{meta['name']}=={meta['version']} \\\n    --hash=sha256:{digest}")
    (REPO / "environment.lock").write_text("\n".join(lines) + "\n")
    print(f"environment.lock: {len(lines) - 3} packages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
