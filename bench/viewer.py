"""Benchmark of the 3D viewer page (pointgs_stages.report.viewer) in headless Chromium: its size and how long it
takes until the first scene is drawn.

Per page (``results/<ds>/viewer/index.html`` of each ``--dataset``, or ``--page`` files), each of ``--repeats``
runs in a fresh Chromium (no cache): the page's size, its scenes and the points it draws, then, from the start of
the page's load (the page's own clock, ``performance.now()``): three.js loaded (the ``viewer-start`` mark),
DOMContentLoaded (after the page's module, so after the first scene's draw call) and the first scene on screen
(``viewer.firstDrawMs``, two frames after its first draw), and the time to switch to another layer and draw it;
medians over the repeats. Headless Chromium has no GPU and draws WebGL with SwiftShader on the CPU, so the times
are those of a machine without a graphics card, and they grow with the machine's load (the table gives the load
average).

Usage: ``.venv/bin/python bench/viewer.py --dataset demo --dataset scannet_sample [--repeats 3] [--screenshots DIR]``
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import Column, bench_parser, emit, machine, progress, table  # noqa: E402

from pointgs_stages.report.browser import Browser, find_chromium  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
COLUMNS = [
    Column("page", "page", "<42"), Column("mb", "MB", ">6.1f"), Column("scenes", "scenes", ">6"),
    Column("points", "points drawn", ">12,"), Column("three_ms", "three.js ms", ">11.0f"),
    Column("parsed_ms", "DOMContentLoaded ms", ">19.0f"), Column("first_draw_ms", "first draw ms", ">13.0f"),
    Column("switch_ms", "layer switch ms", ">15.0f"),
]  # fmt: skip

TIMES = """JSON.stringify({
  three: (performance.getEntriesByName('viewer-start')[0] || {}).startTime,
  parsed: performance.getEntriesByType('navigation')[0].domContentLoadedEventEnd,
  first: viewer.firstDrawMs,
  scenes: document.querySelectorAll('#scenes li').length,
})"""
SWITCH = """new Promise(done => {
  const labelled = document.querySelector('#layers input[value=gt]');
  const layer = viewer.state.layer === 'gt' ? 'pointgs' : (labelled ? 'gt' : 'rgb');
  const t0 = performance.now();
  viewer.showLayer(layer);
  requestAnimationFrame(() => requestAnimationFrame(() => done(performance.now() - t0)));
})"""


def points_drawn(page: Path) -> int:
    """The points the page draws over all its scenes (its scene list's ``shown``)."""
    text = page.read_text()
    start = text.index('<script type="application/json" id="meta">') + len('<script type="application/json" id="meta">')
    meta = json.loads(text[start : text.index("</script>", start)])
    return sum(scene["shown"] for scene in meta["scenes"])


def measure(page: Path, repeats: int, screenshot: Path | None) -> dict:
    """One row: the page's size and the medians of its timings over ``repeats`` fresh Chromiums."""
    runs = []
    for repeat in range(repeats):
        with Browser(width=1280, height=800, timeout=300) as browser:
            browser.open(page)
            browser.wait_for("window.viewer && window.viewer.firstDrawMs", timeout=300)
            times = json.loads(browser.evaluate(TIMES))
            times["switch"] = browser.evaluate(SWITCH, await_promise=True)
            if screenshot is not None and repeat == 0:
                browser.evaluate("viewer.showLayer('pointgs')")
                browser.evaluate("new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)))", True)
                browser.screenshot(screenshot)
            if browser.errors:
                raise RuntimeError(f"{page}: the page logged errors: {browser.errors}")
        runs.append(times)
    median = {key: statistics.median(run[key] for run in runs) for key in ("three", "parsed", "first", "switch")}
    return {
        "page": str(page.relative_to(REPO) if page.is_relative_to(REPO) else page), "mb": page.stat().st_size / 1e6,
        "scenes": runs[0]["scenes"], "points": points_drawn(page), "three_ms": median["three"],
        "parsed_ms": median["parsed"], "first_draw_ms": median["first"], "switch_ms": median["switch"],
        "repeats": repeats,
    }  # fmt: skip


def main() -> int:
    parser = bench_parser(__doc__)
    parser.add_argument("--dataset", action="append", default=[], help="results/<ds>/viewer/index.html; repeatable")
    parser.add_argument("--page", action="append", default=[], type=Path, help="a viewer page; repeatable")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--screenshots", type=Path, default=None, help="folder for one screenshot per page")
    args = parser.parse_args()
    pages = [REPO / "results" / ds / "viewer" / "index.html" for ds in args.dataset] + [p.resolve() for p in args.page]
    if not pages:
        parser.error("name a --dataset or a --page")
    missing = [str(p) for p in pages if not p.is_file()]
    if missing:
        parser.error(f"no such page: {missing[0]} (snakemake results/<ds>/viewer.done makes it)")
    if find_chromium() is None:
        parser.error("Chromium is not installed (apt-get install chromium)")
    rows = []
    for page in pages:
        progress(args, f"{page}: {args.repeats} fresh Chromium runs")
        shot = None if args.screenshots is None else args.screenshots / f"{page.parent.parent.name}_viewer.png"
        rows.append(measure(page, args.repeats, shot))
    info = machine()
    text = table(COLUMNS, rows) + f"\n(medians of {args.repeats} runs; load average {info['load_average']:.1f} on " \
        f"{info['cpus']} CPUs; SwiftShader WebGL, no GPU)"  # fmt: skip
    return emit(args, {"rows": rows, "machine": info}, text)


if __name__ == "__main__":
    sys.exit(main())
