"""Shared helpers of the benchmarks (and of the stress tests).

- `cached_fmu`: build an FMU once into a cache folder and reuse it while it is
  newer than its model file and every generator source.
- `median_time`, `least_time`: the median or the least wall time of warm runs.
- `scaled_error`: max error of a trajectory relative to each signal's scale.
- `IsolatedSimulator`: simulations in a worker process with a timeout, so a
  crash or a hang of the FMU is caught and reported instead of killing the
  caller.
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import statistics
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


# ---- FMU cache ----------------------------------------------------------------
def _generator_files():
    files = list((ROOT / "generator").rglob("*.py")) + list((ROOT / "generator" / "runtime").glob("*"))
    return sorted(f for f in files if f.is_file() and "__pycache__" not in f.parts)


def _generator_mtime():
    return max(f.stat().st_mtime for f in _generator_files())


def _generator_hash():
    import hashlib
    h = hashlib.sha256()
    for f in _generator_files():
        h.update(f.relative_to(ROOT).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


@dataclass
class CachedFMU:
    path: Path
    n_states: int
    generated: bool          # False: reused from the cache
    seconds: float           # generation time (0 when reused)


def cached_fmu(model_file, variant, sensitivities="all", cache_dir="build/benchmarks",
               log=None):
    """The FMU of (model file, variant, sensitivities) in `cache_dir`, generated
    only if it is missing, older than the model file or any generator source, or
    was built from other generator sources (content hash: a work tree edited
    while the FMU was built does not leave a stale FMU looking fresh)."""
    from codesign.generator.build import generate_fmu
    from codesign.generator.loading import load_model
    model_file = Path(model_file)
    if not model_file.is_absolute():
        model_file = ROOT / model_file
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = cache_dir / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    key = f"{model_file.name}|{variant}|{sensitivities}"
    entry = manifest.get(key)
    newest_source = max(model_file.stat().st_mtime, _generator_mtime())
    source_hash = _generator_hash()
    if entry:
        path = cache_dir / entry["file"]
        if (path.exists() and path.stat().st_mtime > newest_source
                and entry.get("generator_hash") == source_hash):
            return CachedFMU(path, entry["n_states"], False, 0.0)
    if log:
        log(f"generating {model_file.name} {variant} (sensitivities {sensitivities}) ...")
    t0 = time.perf_counter()
    built = generate_fmu(load_model(model_file, variant), sensitivities=sensitivities,
                         output_dir=cache_dir)
    seconds = time.perf_counter() - t0
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    if _generator_hash() != source_hash:    # edited while generating: do not trust it
        source_hash = "changed-during-generation"
    manifest[key] = {"file": built.path.name, "n_states": built.n_states,
                     "generator_hash": source_hash}
    manifest_path.write_text(json.dumps(manifest, indent=1))
    return CachedFMU(built.path, built.n_states, True, seconds)


# ---- timing ---------------------------------------------------------------------
def _warm_runs(fn, repeats, budget_s, max_repeats):
    """(wall times of warm runs of fn, the warm-up run's result): without
    `repeats`, as many runs as fit in `budget_s` (1..max); a run under 10 ms
    gets up to 101 (7 samples of a ~0.1 ms run on a shared machine scattered
    the median by +-50 %)."""
    t0 = time.perf_counter()
    result = fn()
    first = time.perf_counter() - t0
    if repeats is None:
        cap = max_repeats if first > 0.01 else max(max_repeats, 101)
        repeats = int(max(1, min(cap, budget_s / max(first, 1e-6))))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times, result


def median_time(fn, repeats=None, budget_s=2.0, max_repeats=7):
    """(median wall time of warm runs of fn, their number, the warm-up run's
    result); the runs as `_warm_runs`."""
    times, result = _warm_runs(fn, repeats, budget_s, max_repeats)
    return statistics.median(times), len(times), result


def least_time(fn, repeats=None, budget_s=2.0, max_repeats=7):
    """As `median_time`, with the least of the runs: the time of a run
    undisturbed by the rest of a shared machine (what `timeit` recommends),
    for comparisons with a cost measured the same way."""
    times, result = _warm_runs(fn, repeats, budget_s, max_repeats)
    return min(times), len(times), result


# ---- errors -----------------------------------------------------------------------
def signal_scales(reference, nominals, floor=1e-3):
    """Scale of each column: its largest |value| over the run, but at least
    `floor * nominal` (a signal that stays ~0 is measured against its nominal)."""
    ref = np.asarray(reference)
    return np.maximum(np.abs(ref).max(axis=0), floor * np.asarray(nominals, dtype=float))


def scaled_error(values, reference, scales):
    """max over time and columns of |values - reference| / scale (inf if not finite)."""
    diff = np.abs(np.asarray(values) - np.asarray(reference)) / scales
    if not np.all(np.isfinite(diff)):
        return math.inf
    return float(diff.max()) if diff.size else 0.0


def pareto(points):
    """Work-precision front: (error, time) pairs sorted by error, keeping only
    points that no other point beats in both."""
    pts = sorted((e, t) for e, t in points if e > 0 and math.isfinite(e) and t > 0)
    front = []
    for e, t in pts:
        if not front or t < front[-1][1]:
            front.append((e, t))
    return front


def time_at_error(points, target):
    """Time a solver needs to reach `target` error, interpolated log-log on its
    work-precision front; None outside the errors it reached."""
    front = pareto(points)
    if not front:
        return None
    if target < front[0][0] * (1 - 1e-12):
        return None
    if target >= front[-1][0]:
        return front[-1][1]
    for (e0, t0), (e1, t1) in zip(front, front[1:]):
        if e0 <= target <= e1:
            w = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + w * (math.log(t1) - math.log(t0)))
    return None


def fmt(v, spec=".2e"):
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf"
    return format(v, spec)


def write_json(path, data):
    def default(o):
        if isinstance(o, (np.floating, np.integer)):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, Path):
            return str(o)
        return str(o)

    def clean(o):
        if isinstance(o, float) and not math.isfinite(o):
            return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        return o
    Path(path).write_text(json.dumps(clean(data), indent=2, default=default))


# ---- isolated simulations -----------------------------------------------------------
def _worker(conn, fmu_path, outputs):
    """Loop: receive (parameters, kwargs), simulate, send back a summary."""
    sys.path.insert(0, str(ROOT))
    from codesign.optimizer import FMURunner, SimulationError
    runner = FMURunner(fmu_path)
    conn.send(("ready", None))
    while True:
        msg = conn.recv()
        if msg is None:
            break
        parameters, kwargs = msg
        try:
            res = runner.simulate(parameters, outputs=outputs, **kwargs)
            data = np.column_stack([res[n] for n in outputs]) if outputs else np.empty((0, 0))
            conn.send(("ok", {"finite": bool(np.all(np.isfinite(data))),
                              "final": {n: float(res[n][-1]) for n in outputs},
                              "max_abs": {n: float(np.max(np.abs(res[n]))) for n in outputs},
                              "time_end": float(res["time"][-1])}))
        except SimulationError as exc:
            conn.send(("simulation_error", str(exc)))
        except Exception as exc:   # anything else is a bug worth reporting
            conn.send(("exception", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    runner.close()


class IsolatedSimulator:
    """FMU simulations in a separate process; `run` returns (outcome, detail)
    with outcome in ok | simulation_error | exception | crashed | timeout.

    A crash or a timeout ends the worker; the next `run` starts a new one."""

    def __init__(self, fmu_path, outputs, timeout_s=30.0):
        self.fmu_path, self.outputs, self.timeout_s = str(fmu_path), list(outputs), timeout_s
        # fork: no re-import of the caller's main module (scripts, pytest); the
        # worker opens its own FMU instance
        self._ctx = mp.get_context("fork")
        self._proc = self._conn = None

    def _start(self):
        parent, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(target=_worker, args=(child, self.fmu_path, self.outputs),
                                       daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        if not parent.poll(60):
            self._stop()
            raise RuntimeError("the simulation worker did not start within 60 s")
        parent.recv()

    def _stop(self):
        if self._proc is not None and self._proc.pid is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join(5)
        self._proc = self._conn = None

    def run(self, parameters, **kwargs):
        if self._proc is None or not self._proc.is_alive():
            self._start()
        self._conn.send((dict(parameters), kwargs))
        if not self._conn.poll(self.timeout_s):
            self._stop()
            return "timeout", f"no answer within {self.timeout_s} s"
        try:
            return self._conn.recv()
        except (EOFError, ConnectionError):
            code = self._proc.exitcode if self._proc is not None else None
            self._stop()
            return "crashed", f"worker died (exit code {code})"

    def close(self):
        if self._conn is not None and self._proc is not None and self._proc.is_alive():
            try:
                self._conn.send(None)
                self._proc.join(5)
            except (BrokenPipeError, OSError):
                pass
        self._stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---- the record of a run ---------------------------------------------------------
RESULTS_DIR = ROOT / "benchmarks" / "results"


def run_metadata(argv=None):
    """Command, date, machine and versions: what a results file must say about
    the run it comes from."""
    import datetime
    import os
    import platform
    import subprocess
    versions = {"python": platform.python_version()}
    for module in ("numpy", "scipy", "sympy", "fmpy", "casadi"):
        try:
            versions[module] = __import__(module).__version__
        except Exception:       # an optional peer missing
            versions[module] = None
    try:
        from codesign.generator.build import find_c_compiler
        cc = subprocess.run([find_c_compiler(), "--version"], capture_output=True, text=True)
        versions["cc"] = cc.stdout.splitlines()[0] if cc.stdout else None
    except Exception:
        versions["cc"] = None
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, cwd=ROOT).stdout.strip() or None
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "generator", "benchmarks"],
                                capture_output=True, text=True, cwd=ROOT).stdout.strip())
    return {"command": " ".join(["python"] + list(sys.argv if argv is None else argv)),
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "machine": {"system": platform.platform(), "cpu": cpu, "cores": os.cpu_count(),
                        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg")
                        else None},
            "versions": versions, "git_commit": commit, "work_tree_modified": dirty}


def metadata_markdown(meta):
    v = ", ".join(f"{k} {val}" for k, val in meta["versions"].items() if val)
    m = meta["machine"]
    load = (" (load average at the start " + " / ".join(f"{x:.2f}" for x in m["load_average"]) + ")"
            if m.get("load_average") else "")
    commit = meta["git_commit"] or "?"
    if meta["work_tree_modified"]:
        commit += " + uncommitted changes"
    return (f"- command: `{meta['command']}`\n- date: {meta['date']}\n"
            f"- machine: {m['cpu']}, {m['cores']} cores, {m['system']}{load}\n"
            f"- versions: {v}\n- commit: {commit}\n")


def write_record(name, title, meta, markdown, data, directory=RESULTS_DIR):
    """`directory`/name.md (title, how the run was made, then `markdown`) and
    name.json (meta + data)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"{name}.md").write_text(f"# {title}\n\n{metadata_markdown(meta)}\n{markdown}")
    write_json(directory / f"{name}.json", {"meta": meta, **data})
    return directory / f"{name}.md", directory / f"{name}.json"


def save_results(out, name, meta, data, fig, record=None):
    """OUT/results.json (meta + data) and OUT/name.png (fig); with `record`
    (title, markdown), also the record in benchmarks/results/ (write_record).
    Says what it wrote."""
    out = Path(out)
    write_json(out / "results.json", {"meta": meta, **data})
    fig.savefig(out / f"{name}.png", dpi=100)
    print(f"\nwrote {out / 'results.json'} and {out / f'{name}.png'}")
    if record is not None:
        written = write_record(name, record[0], meta, record[1], data)
        print(f"wrote {written[0]} and {written[1]}")
