"""Parallel evaluation: local pool vs a real dask.distributed cluster on
loopback, and a worker lost in the middle of a sweep."""
import os
import signal
import subprocess
import sys
import threading
import time

import cloudpickle
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER, ROOT
from codesign.optimizer.parallel import DaskMap, ProcessMap, SerialMap, final_values, sweep

pytest.importorskip("distributed")
# the slow task below is shipped to the workers by value, not by module name
cloudpickle.register_pickle_by_value(sys.modules[__name__])

L_VALUES = np.linspace(0.8, 1.2, 16)


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return str(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L").path)


class Cluster:
    """A scheduler and two single-threaded workers as separate processes on 127.0.0.1."""

    def __init__(self, tmp_path, n_workers=2):
        self.file = tmp_path / "scheduler.json"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests"),
                                                           str(ROOT / "tests" / "optimizer")]))
        dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
        self.scheduler = subprocess.Popen(
            dask + ["--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                    "--scheduler-file", str(self.file)],
            env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self._wait(lambda: self.file.exists() and self.file.stat().st_size > 0, "scheduler")
        import json
        self.address = json.loads(self.file.read_text())["address"]
        assert self.address.startswith("tcp://127.0.0.1:")
        worker = [sys.executable, "-m", "distributed.cli.dask_worker"]
        self.workers = [subprocess.Popen(
            worker + ["--scheduler-file", str(self.file), "--nthreads", "1", "--no-nanny",
                      "--host", "127.0.0.1", "--no-dashboard"],
            env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            for _ in range(n_workers)]

    @staticmethod
    def _wait(ok, what, timeout=60):
        t0 = time.time()
        while not ok():
            if time.time() - t0 > timeout:
                raise TimeoutError(f"{what} did not start in {timeout} s")
            time.sleep(0.1)

    def wait_for_workers(self, client, n):
        self._wait(lambda: len(client.scheduler_info()["workers"]) >= n, f"{n} workers")

    def close(self):
        # workers first, then the scheduler; whatever does not stop in 3 s is killed
        for group in (self.workers, [self.scheduler]):
            for p in group:
                if p.poll() is None:
                    p.terminate()
            for p in group:
                try:
                    p.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def slow_final_values(runner, item):
    time.sleep(0.25)           # long enough to lose a worker in the middle of a sweep
    return final_values(runner, item)


def test_local_pool_matches_serial(fmu):
    with SerialMap(fmu) as m:
        serial = sweep(m, {}, "L", L_VALUES)
    with ProcessMap(fmu, workers=2) as m:
        pooled = sweep(m, {}, "L", L_VALUES)
    assert pooled == serial
    assert len({r["J"] for r in serial}) == len(L_VALUES)   # the sweep really varies J


def _extraction_folder(runner, item):
    return runner._tmp


def test_pool_workers_remove_their_unzipped_fmus(fmu, tmp_path):
    """Each worker unzips the FMU into a temporary folder; the worker processes
    leave through os._exit (no atexit), and the folders must go with them.
    (A copy of the FMU: forked workers inherit this process's runner of the
    original, and with it this process's folder.)"""
    import shutil
    copy = tmp_path / "copy.fmu"
    shutil.copy(fmu, copy)
    with ProcessMap(str(copy), workers=2) as m:
        folders = set(m.map(_extraction_folder, range(8)))
        assert folders and all(os.path.isdir(f) for f in folders)
    assert not [f for f in folders if os.path.exists(f)], folders


def test_a_runner_left_open_removes_its_folder_at_exit(fmu):
    code = ("import sys; from codesign.optimizer import FMURunner; r = FMURunner(sys.argv[1]); "
            "r.simulate(); print(r._tmp)")
    proc = subprocess.run([sys.executable, "-c", code, fmu], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    folder = proc.stdout.strip().splitlines()[-1]
    assert folder and not os.path.exists(folder)


def test_dask_cluster_matches_local_pool(fmu, cluster):
    with ProcessMap(fmu, workers=2) as m:
        local = sweep(m, {}, "L", L_VALUES)
    with DaskMap(fmu, cluster.address) as m:
        cluster.wait_for_workers(m.client, 2)
        remote = sweep(m, {}, "L", L_VALUES)
        # both workers did work, each with its own FMU instance
        pids = m.client.run(os.getpid)
    assert remote == local
    assert len(pids) == 2


def test_lost_worker_does_not_lose_samples(fmu, cluster):
    items = [({"L": float(v)}, ["J"], 1e-10) for v in L_VALUES]
    with SerialMap(fmu) as m:
        expected = m.map(final_values, items)
    with DaskMap(fmu, cluster.address) as m:
        cluster.wait_for_workers(m.client, 2)
        out = {}
        thread = threading.Thread(target=lambda: out.update(r=m.map(slow_final_values, items)))
        thread.start()
        time.sleep(1.0)                         # a few samples done, most not
        assert thread.is_alive(), "the sweep ended before a worker could be lost"
        victim = cluster.workers[0]
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=10)
        thread.join(timeout=60)
        assert not thread.is_alive(), "the sweep did not finish after losing a worker"
        assert len(m.client.scheduler_info()["workers"]) == 1
    assert out["r"] == expected
