"""The animation's sizes and speed: codesign animate on the loader, its page, its first frame.

Issue 30's targets: the loader's page with 5 designs over its 3 s under 2 MB and
interactive within 1 s of opening; ``codesign animate`` on the loader under 5 s.

  animate, in process   `codesign animate` (main) with 5 designs: 5 simulations, the
                        scene, the page written; the least of a few runs
  animate, command      the same as a new process (Python's start and imports included)
  page size             the HTML file (data, SVG, script; nothing else is loaded)
  first frame           from the navigation's start to the player's first frame drawn
                        (``codesignPlayer.readyAt``) in headless Chromium; the least
                        of a few loads
  seek                  one ``codesignPlayer.seek(t)``: a frame of every design, mean
  GIF                   a GIF of one design at 10 frames per second (not with --quick)

    python benchmarks/animate.py [--quick] [--output-dir DIR] [--fmu-cache DIR] [--fmu F]
                                 [--record]

--record also writes the table, and how the run was made (command, date, machine,
commit), to benchmarks/results/animate.md and animate.json.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import ROOT, cached_fmu, run_metadata, write_record  # noqa: E402

LOADER = ROOT / "fmus" / "loader.py"
# five loader designs: the nominal one and the pin A moved and the controller's a1 changed
DESIGNS = ["x_A=0.4211", "x_A=0.40", "x_A=0.44", "a1=60000", "a1=90000,y_A=-0.035"]
TARGETS = {"animate, command": 5.0, "page size": 2.0, "first frame": 1.0}


def _least(fn, repeats):
    best = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    return best


def _browser_times(page_path, loads, seeks):
    chromium = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                     if shutil.which(n)), None)
    if chromium is None:
        return None, None, "no chromium on PATH"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None, None, "playwright not installed"
    first, seek_ms = None, None
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        for _ in range(loads):
            page = b.new_page(viewport={"width": 1000, "height": 900})
            page.goto(Path(page_path).resolve().as_uri())
            page.wait_for_function("window.codesignPlayer && window.codesignPlayer.ready")
            ms = page.evaluate("window.codesignPlayer.readyAt")
            first = ms if first is None else min(first, ms)
            seek_ms = page.evaluate(f"""() => {{
                const p = window.codesignPlayer, t0 = performance.now();
                for (let k = 0; k < {seeks}; k++) p.seek(p.duration * k / {seeks});
                return (performance.now() - t0) / {seeks}; }}""")
            page.close()
        b.close()
    return first / 1e3, seek_ms / 1e3, ""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one run of each, no GIF (a smoke run)")
    ap.add_argument("--output-dir", default="results/benchmarks/animate", metavar="DIR")
    ap.add_argument("--fmu-cache", default="build/benchmarks", metavar="DIR")
    ap.add_argument("--fmu", help="an .fmu of the loader to use instead of the cached one")
    ap.add_argument("--record", action="store_true",
                    help="also write benchmarks/results/animate.md (the table, command, date, "
                         "machine)")
    args = ap.parse_args(argv)
    meta = run_metadata(argv)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    from codesign.optimizer.animate import read_visual
    from codesign.optimizer.cli import main as codesign
    fmu = Path(args.fmu) if args.fmu else cached_fmu(LOADER, "nominal", "none",
                                                     cache_dir=args.fmu_cache).path
    if read_visual(fmu) is None:
        print(f"{fmu.name} has no visual description: nothing to measure")
        return 1
    repeats = 1 if args.quick else 3
    page = out / "loader.html"
    cmd = ["animate", str(fmu), "--output", str(page)] + [a for d in DESIGNS
                                                          for a in ("--design", d)]
    rows = {}
    rows["animate, in process"] = (_least(lambda: codesign(cmd), repeats), "s")
    rows["animate, command"] = (_least(lambda: subprocess.run(
        [sys.executable, "-m", "codesign.optimizer", *cmd], check=True,
        stdout=subprocess.DEVNULL), repeats), "s")
    rows["page size"] = (page.stat().st_size / 1e6, "MB")
    first, seek, why = _browser_times(page, repeats, 20 if args.quick else 100)
    rows["first frame"] = (first, "s") if first is not None else (None, why)
    rows["seek"] = (seek, "s") if seek is not None else (None, why)
    if not args.quick:
        gif = out / "loader.gif"
        rows["GIF, 1 design, 10 fps"] = (_least(lambda: codesign(
            ["animate", str(fmu), "--output", str(gif), "--fps", "10"]), 1), "s")
    heading = f"codesign animate on {fmu.name}: {len(DESIGNS)} designs over its 3 s"
    print(f"\n{heading}")
    print(f"{'':24s}{'value':>10s}  {'unit':4s}{'target':>10s}")
    table = ["| what | value | unit | target |", "|---|---:|---|---|"]
    for name, (value, unit) in rows.items():
        target = TARGETS.get(name)
        shown = f"{value:10.3f}" if value is not None else f"{'-':>10s}"
        print(f"{name:24s}{shown}  {unit if value is not None else '':4s}"
              f"{(f'< {target:g}' if target else ''):>10s}"
              + (f"  ({unit})" if value is None else ""))
        table.append(f"| {name} | {shown.strip()} | {unit} | {f'< {target:g}' if target else ''} |")
    data = {k: {"value": v, "unit": u, "target": TARGETS.get(k)} for k, (v, u) in rows.items()}
    (out / "results.json").write_text(json.dumps({"meta": meta, "rows": data}, indent=1))
    print(f"wrote {out / 'results.json'}, {page}")
    if args.record:
        written = write_record("animate", "Animation: sizes and speed", meta,
                               heading + "\n\n" + "\n".join(table) + "\n", {"rows": data})
        print(f"wrote {written[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
