"""One small parallel interface: `mapper.map(task, items) -> list`.

`task(runner, item)` is a module-level (picklable) function; `runner` is an
`FMURunner` of the mapper's FMU, created once per worker (process, or thread
of a Dask worker) and reused for every item it runs.  Results come back in
the order of `items`.

- `SerialMap(fmu)`                 in this process (reference, and 1 core)
- `ProcessMap(fmu, workers=None)`  a local process pool (default)
- `DaskMap(fmu, address)`          a Dask distributed cluster; tasks of a lost
                                   worker are re-run by the scheduler
- `make_map(fmu, workers=None, scheduler=None)` picks one of them

With Dask the FMU path must be readable by the workers (same machine or a
shared file system).
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .runner import FMURunner, SimulationError, OPTIMISER_PATH

_local = threading.local()


def worker_runner(fmu, path=None):
    """The FMURunner of `fmu` (simulating on `path`, default the optimiser's)
    for this process and thread, created on first use."""
    cache = getattr(_local, "runners", None)
    if cache is None:
        cache = _local.runners = {}
    key = (str(Path(fmu).resolve()), path or OPTIMISER_PATH)
    if key not in cache:
        cache[key] = FMURunner(key[0], path=key[1])
    return cache[key]


def _run(fmu, task, item):
    return task(worker_runner(fmu), item)


def _run_chunk(fmu, task, items):
    runner = worker_runner(fmu)
    return [task(runner, item) for item in items]


class SerialMap:
    """Runs every item here, with one runner."""
    workers = 1

    def __init__(self, fmu):
        self.fmu = str(fmu)

    def map(self, task, items):
        runner = worker_runner(self.fmu)
        return [task(runner, item) for item in items]

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _warm(fmu):
    worker_runner(fmu)
    return os.getpid()


class ProcessMap(SerialMap):
    """A local process pool; each worker process loads the FMU once (initializer)."""

    def __init__(self, fmu, workers=None):
        super().__init__(fmu)
        self.workers = workers or os.cpu_count() or 1
        self._pool = ProcessPoolExecutor(self.workers, initializer=worker_runner,
                                         initargs=(self.fmu,))

    def warm(self):
        """Start every worker (and its FMU) now rather than at the first map."""
        list(self._pool.map(_warm, [self.fmu] * self.workers * 2))

    def map(self, task, items):
        items = list(items)
        # contiguous chunks, a few per worker: little pickling, still balanced
        n = max(1, min(len(items), self.workers * 4))
        chunks = [c.tolist() if isinstance(c, np.ndarray) else c
                  for c in _split(items, n)]
        futures = [self._pool.submit(_run_chunk, self.fmu, task, c) for c in chunks]
        out = []
        for f in futures:
            out.extend(f.result())
        return out

    def close(self):
        self._pool.shutdown(wait=True, cancel_futures=True)


def _split(items, n):
    k, r = divmod(len(items), n)
    out, i = [], 0
    for j in range(n):
        size = k + (1 if j < r else 0)
        if size:
            out.append(items[i:i + size])
        i += size
    return out


class DaskMap(SerialMap):
    """Items as Dask tasks on the cluster at `address` (e.g. 'tcp://127.0.0.1:8786').

    A worker lost in the middle of a sweep loses no samples: the scheduler
    re-runs its unfinished (and finished but not yet gathered) tasks on the
    other workers; `retries` covers tasks that fail for other reasons."""

    def __init__(self, fmu, address, *, retries=2, timeout=30):
        super().__init__(fmu)
        from distributed import Client
        self.address = address
        self.retries = retries
        self.client = Client(address, timeout=timeout, set_as_default=False)
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))

    def map(self, task, items):
        items = list(items)
        futures = self.client.map(_run, [self.fmu] * len(items), [task] * len(items), items,
                                  pure=False, retries=self.retries)
        return self.client.gather(futures)

    def close(self):
        self.client.close()


def make_map(fmu, workers=None, scheduler=None):
    """Dask when a scheduler address is given, else a local pool (serial for 1 worker)."""
    if scheduler:
        return DaskMap(fmu, scheduler)
    if workers == 1:
        return SerialMap(fmu)
    return ProcessMap(fmu, workers)


# ---- tasks ---------------------------------------------------------------------------

def final_values(runner, item):
    """Simulate `item = (parameters, outputs, relative_tolerance)`; the outputs at
    the end time, or {"error": message} for a design that does not simulate."""
    parameters, outputs, rtol, *rest = item      # (..., path) optional
    path = rest[0] if rest else None
    try:
        # only the end values are wanted: one communication interval where that
        # gives the same steps (see FMURunner.steps_independent_of_the_grid)
        one = runner.steps_independent_of_the_grid(path)
        res = runner.simulate(parameters, outputs, relative_tolerance=rtol,
                              output_interval=runner.stop_time if one else None, path=path)
    except SimulationError as exc:
        return {"error": str(exc)}
    return {n: float(res[n][-1]) for n in outputs}


def simulate_outputs(runner, item):
    """Simulate `item = (parameters, outputs, relative_tolerance, stop_time,
    output_interval, path, fmu)`: {"data": {name: array}} (with "time"), or
    {"error": message} for a design that does not simulate.  `fmu` (None: the
    map's) lets one pool serve several FMUs of a study."""
    parameters, outputs, rtol, stop, interval, path, fmu = item
    if fmu is not None:
        runner = worker_runner(fmu, path)
    try:
        res = runner.simulate(parameters, outputs, relative_tolerance=rtol, stop_time=stop,
                              output_interval=interval, path=path)
    except SimulationError as exc:
        return {"error": str(exc)}
    return {"data": {n: np.asarray(res[n], dtype=float) for n in res.dtype.names}}


def sweep(mapper, base, name, values, outputs=("J",), relative_tolerance=1e-10, path=None):
    """Final outputs for `base` with `name` set to each of `values` (`path`: the
    runner's simulation path, None: the optimiser's default)."""
    items = [({**base, name: float(v)}, list(outputs), relative_tolerance, path)
             for v in values]
    return mapper.map(final_values, items)
