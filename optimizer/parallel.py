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

A pool worker ends when the process that made the pool dies, even by
``kill -9`` (`exit_with_parent`).  A worker that dies (an FMU that crashes
its process) loses no sweep: the
items it was running are run again on a fresh worker, up to `retries` more
times each, and an item that kills its worker every time comes back as
{"error": ...} in its place, the others with their results.

With Dask the FMU path must be readable by the workers (same machine or a
shared file system).
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from .runner import FMURunner, SimulationError, OPTIMISER_PATH

__all__ = ["SerialMap", "ProcessMap", "DaskMap", "make_map", "sweep", "final_values",
           "simulate_outputs", "worker_runner", "lost_item", "exit_with_parent"]

_local = threading.local()


def worker_runner(fmu, path=None, max_wall_time=None):
    """The runner of an FMU for this process and thread, created on first use.

    Parameters
    ----------
    fmu : str or pathlib.Path
        The .fmu file.
    path : str, optional
        The runner's simulation path (default: the optimiser's, "auto").
    max_wall_time : float, optional
        The runner's budget of one simulation in s (default: none).

    Returns
    -------
    codesign.optimizer.runner.FMURunner
        The same runner on every call with the same FMU, path and budget in
        this process and thread (a caller never changes a shared runner's
        settings: another budget is another runner).
    """
    cache = getattr(_local, "runners", None)
    if cache is None:
        cache = _local.runners = {}
    key = (str(Path(fmu).resolve()), path or OPTIMISER_PATH, max_wall_time)
    if key not in cache:
        cache[key] = FMURunner(key[0], path=key[1], max_wall_time=max_wall_time)
    return cache[key]


PARENT_POLL_S = 0.25        # how often a pool worker checks that its parent is alive
_PR_SET_PDEATHSIG = 1       # linux/prctl.h


def _exit_if_orphaned(parent):
    if os.getppid() != parent:          # reparented: the study is gone
        os._exit(1)


def _watch_parent(parent):
    while True:
        _exit_if_orphaned(parent)
        time.sleep(PARENT_POLL_S)


def exit_with_parent(parent):
    """Make this (worker) process end when its parent process dies, however it dies.

    A worker of a study killed by ``kill -9`` would otherwise sleep forever,
    reparented.  On Linux, ``prctl(PR_SET_PDEATHSIG)`` has the kernel send
    SIGUSR1 at once; its handler checks that the parent process is really
    gone (the signal also comes when only the parent's thread that started
    the worker ends) and exits.  Everywhere, a daemon thread checks the
    parent's pid every `PARENT_POLL_S` s and exits: it also acts while the
    worker is inside the FMU's C code, where a Python signal handler waits.

    Parameters
    ----------
    parent : int
        The parent's pid (``os.getpid()`` in the parent).
    """
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            signal.signal(signal.SIGUSR1, lambda signum, frame: _exit_if_orphaned(parent))
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGUSR1), 0, 0, 0)
        except (OSError, AttributeError, ValueError):
            pass                        # the watchdog below still ends it
    _exit_if_orphaned(parent)           # the parent may have died before the prctl
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="codesign-parent-watchdog").start()


def _init_worker(fmu, parent):
    exit_with_parent(parent)
    worker_runner(fmu)


def _run(fmu, task, item):
    return task(worker_runner(fmu), item)


def _run_chunk(fmu, task, items):
    runner = worker_runner(fmu)
    return [task(runner, item) for item in items]


class SerialMap:
    """A map that runs every item here, one after the other, with one runner.

    The reference of the parallel maps, and the choice on one core.  All maps
    have the same interface: ``map(task, items)``, `close`, use as a context
    manager, and the attribute ``workers``.

    Parameters
    ----------
    fmu : str or pathlib.Path
        The .fmu file the tasks' runner simulates.

    Examples
    --------
    >>> with SerialMap(fmu_path) as mapper:
    ...     rows = sweep(mapper, {}, "L", [0.8, 1.0, -1.0])
    >>> [f"{r['J']:.4f}" if "error" not in r else "failed" for r in rows]
    ['0.0084', '0.0287', 'failed']
    """
    workers = 1

    def __init__(self, fmu):
        self.fmu = str(fmu)

    def map(self, task, items):
        """Run the task on every item; the results in the order of the items.

        Parameters
        ----------
        task : callable
            A module-level (picklable) function ``task(runner, item)``, where
            runner is the worker's `codesign.optimizer.runner.FMURunner` of the map's FMU.
        items : iterable
            The items, each picklable.

        Returns
        -------
        list
            The task's results.
        """
        runner = worker_runner(self.fmu)
        return [task(runner, item) for item in items]

    def close(self):
        """Release the map's resources (nothing to release for the serial map)."""
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _warm(fmu):
    worker_runner(fmu)
    return os.getpid()


def lost_item(attempts):
    """The result of an item whose worker process died on every attempt.

    Parameters
    ----------
    attempts : int
        How many times it was run.

    Returns
    -------
    dict
        {"error": message}, the form of a failed item's result.

    Examples
    --------
    >>> lost_item(3)["error"]
    'the worker process died while running this item, 3 times (the FMU crashed it or ...)'
    """
    return {"error": f"the worker process died while running this item, {attempts} times "
                     f"(the FMU crashed it or it ran out of memory)"}


class ProcessMap(SerialMap):
    """A map on a local process pool; each worker process loads the FMU once.

    A worker that dies (an FMU that crashes its process) breaks the pool: it
    is rebuilt, and the items that were lost are run again one at a time (so
    that the one that kills its worker is known), each up to `retries` more
    times; an item that kills its worker every time comes back as
    ``lost_item(...)``.  An exception raised by a task is raised by `map`.

    Parameters
    ----------
    fmu : str or pathlib.Path
        The .fmu file.
    workers : int, optional
        The number of processes (default: the number of cores).
    retries : int, optional
        How many more times a lost item is run (default 2).

    Attributes
    ----------
    lost_workers : int
        The pools broken by a dying worker so far.
    """

    def __init__(self, fmu, workers=None, *, retries=2):
        super().__init__(fmu)
        self.workers = workers or os.cpu_count() or 1
        self.retries = retries
        self.lost_workers = 0            # pools broken by a dying worker so far
        self._pool = self._new_pool()

    def _new_pool(self):
        return ProcessPoolExecutor(self.workers, initializer=_init_worker,
                                   initargs=(self.fmu, os.getpid()))

    def _rebuild(self):
        self.lost_workers += 1
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = self._new_pool()

    def warm(self):
        """Start every worker (and load its FMU) now rather than at the first map."""
        list(self._pool.map(_warm, [self.fmu] * self.workers * 2))

    def map(self, task, items):
        """Run the task on every item in the pool; the results in the order of the items.

        The items go out in contiguous chunks, a few per worker.

        Parameters
        ----------
        task : callable
            A module-level (picklable) function ``task(runner, item)``, where
            runner is the worker's `codesign.optimizer.runner.FMURunner` of the map's FMU.
        items : iterable
            The items, each picklable.

        Returns
        -------
        list
            The task's results; ``lost_item(n)`` for an item that killed its worker
            on every attempt.
        """
        items = list(items)
        # contiguous chunks, a few per worker: little pickling, still balanced
        n = max(1, min(len(items), self.workers * 4))
        out, lost, start = [None] * len(items), [], 0
        futures = []
        for chunk in _split(items, n):
            futures.append((start, len(chunk),
                            self._pool.submit(_run_chunk, self.fmu, task, chunk)))
            start += len(chunk)
        broken = False
        for first, size, f in futures:
            try:
                out[first:first + size] = f.result()
            except BrokenProcessPool:
                broken = True
                lost.extend(range(first, first + size))
        if broken:
            self._rebuild()
        for k in lost:                  # one at a time: whoever breaks the pool is known
            for attempt in range(1, self.retries + 2):
                try:
                    out[k] = self._pool.submit(_run, self.fmu, task, items[k]).result()
                    break
                except BrokenProcessPool:
                    self._rebuild()
                    if attempt == self.retries + 1:
                        out[k] = lost_item(attempt)
        return out

    def close(self):
        """Shut the pool down (its workers remove their unzipped FMUs)."""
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
    """A map whose items are tasks on a Dask distributed cluster.

    A worker lost in the middle of a sweep loses no items: the scheduler runs
    its unfinished tasks again on other workers; `retries` covers tasks that
    fail for other reasons.  A task that kills every worker it runs on comes
    back as {"error": ...}.  The FMU path must be readable by the workers (the
    same machine or a shared file system).

    Parameters
    ----------
    fmu : str or pathlib.Path
        The .fmu file.
    address : str
        The scheduler's address, e.g. "tcp://127.0.0.1:8786".
    retries : int, optional
        Dask's retries of a failed task (default 2).
    timeout : float, optional
        How long to try to connect to the scheduler, in s (default 30).

    Raises
    ------
    ValueError
        If the address is malformed (an unknown scheme, no port).
    OSError
        If the scheduler cannot be reached within `timeout`.
    """

    def __init__(self, fmu, address, *, retries=2, timeout=30):
        super().__init__(fmu)
        from distributed import Client
        from distributed.comm.addressing import parse_address
        from distributed.comm.registry import get_backend
        # a malformed address is refused before a Client is made: one that fails
        # on it stays half-built, and its finalizer then blocks the exit for 2 x
        # its timeout
        scheme, location = parse_address(address)
        backend = get_backend(scheme)                      # an unknown scheme
        if scheme != "inproc":
            backend.get_address_host_port(location)        # no host:port
        self.address = address
        self.retries = retries
        self.client = Client(address, timeout=timeout, set_as_default=False)

    @property
    def workers(self):
        """The cluster's workers now (at least 1): workers join and leave while it runs."""
        return max(1, len(self.client.nthreads()))

    def map(self, task, items):
        """Run the task on every item on the cluster; the results in the order of the items.

        Parameters
        ----------
        task : callable
            A module-level (picklable) function ``task(runner, item)``, where
            runner is the worker's `codesign.optimizer.runner.FMURunner` of the map's FMU.
        items : iterable
            The items, each picklable.

        Returns
        -------
        list
            The task's results; {"error": ...} for an item that killed the
            workers it ran on, also when it ran alone.
        """
        items = list(items)
        from distributed import KilledWorker
        futures = self.client.map(_run, [self.fmu] * len(items), [task] * len(items), items,
                                  pure=False, retries=self.retries)
        try:
            return self.client.gather(futures)
        except KilledWorker:
            pass
        out, lost = [], []
        for k, f in enumerate(futures):
            try:
                out.append(f.result())
            except KilledWorker:
                out.append(None)
                lost.append(k)
        # the scheduler blames every task a dying worker was running or holding:
        # run each again alone, and only one that kills its worker then is lost
        for k in lost:
            try:
                out[k] = self.client.submit(_run, self.fmu, task, items[k], pure=False,
                                            retries=self.retries).result()
            except KilledWorker as exc:
                out[k] = {"error": f"the task killed the Dask workers it ran on, also when "
                                   f"it ran alone ({exc})"}
        return out

    def close(self):
        """Close the connection to the cluster (the cluster keeps running)."""
        self.client.close()


def make_map(fmu, workers=None, scheduler=None):
    """The map for a number of workers or a scheduler.

    Parameters
    ----------
    fmu : str or pathlib.Path
        The .fmu file.
    workers : int, optional
        The local processes (default: the cores); 1 gives a `SerialMap`.
    scheduler : str, optional
        A Dask scheduler address: a `DaskMap` (`workers` is then ignored).

    Returns
    -------
    SerialMap or ProcessMap or DaskMap
    """
    if scheduler:
        return DaskMap(fmu, scheduler)
    if workers == 1:
        return SerialMap(fmu)
    return ProcessMap(fmu, workers)


# ---- tasks ---------------------------------------------------------------------------

def final_values(runner, item):
    """Task: simulate one design and return its outputs at the end time.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The worker's runner.
    item : tuple
        (parameters, outputs, relative_tolerance) or (parameters, outputs,
        relative_tolerance, path): {parameter: value}, the output names, the
        tolerance, the simulation path (None: the runner's).

    Returns
    -------
    dict
        {output: final value}, or {"error": message} for a design that does
        not simulate.
    """
    parameters, outputs, rtol, *rest = item      # (..., path) optional
    path = rest[0] if rest else None
    try:
        # only the end values are wanted: one communication interval where that
        # gives the same steps (see FMURunner.steps_independent_of_the_grid)
        one = runner.steps_independent_of_the_grid(path)
        res = runner.simulate(parameters, outputs, relative_tolerance=rtol,
                              output_interval=runner.stop_time_for(parameters) if one else None,
                              path=path)
    except SimulationError as exc:
        return {"error": str(exc)}
    return {n: float(res[n][-1]) for n in outputs}


def simulate_outputs(runner, item):
    """Task: simulate one design and return its whole trajectory.

    Parameters
    ----------
    runner : codesign.optimizer.runner.FMURunner
        The worker's runner.
    item : tuple
        (parameters, outputs, relative_tolerance, stop_time, output_interval,
        path, fmu, max_wall_time); `fmu` (None: the map's) lets one pool serve
        several FMUs of a study.

    Returns
    -------
    dict
        {"data": {name: numpy.ndarray}} with "time", or {"error": message} for
        a design that does not simulate.
    """
    parameters, outputs, rtol, stop, interval, path, fmu, budget = item
    if fmu is not None:
        runner = worker_runner(fmu, path)
    try:
        res = runner.simulate(parameters, outputs, relative_tolerance=rtol, stop_time=stop,
                              output_interval=interval, path=path, max_wall_time=budget)
    except SimulationError as exc:
        return {"error": str(exc)}
    return {"data": {n: np.asarray(res[n], dtype=float) for n in res.dtype.names}}


def sweep(mapper, base, name, values, outputs=("J",), relative_tolerance=1e-10, path=None):
    """The final outputs of a design with one parameter set to each of several values.

    Parameters
    ----------
    mapper : SerialMap or ProcessMap or DaskMap
        The map that runs the simulations.
    base : dict
        The other parameter values.
    name : str
        The swept parameter.
    values : iterable of float
        Its values.
    outputs : sequence of str, optional
        The outputs reported (default ("J",)).
    relative_tolerance : float, optional
        The tolerance of the simulations (default 1e-10).
    path : str, optional
        The runner's simulation path (None: the optimiser's default).

    Returns
    -------
    list of dict
        One `final_values` result per value, in order.
    """
    items = [({**base, name: float(v)}, list(outputs), relative_tolerance, path)
             for v in values]
    return mapper.map(final_values, items)
