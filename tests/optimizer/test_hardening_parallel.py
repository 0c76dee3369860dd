"""A worker process that dies in a sweep (an FMU that crashes it) loses no
other item: the lost items run again on a fresh worker, and an item that
kills its worker every time comes back as {"error": ...}."""
import os
import sys
import time

import cloudpickle
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.optimizer.parallel import DaskMap, ProcessMap, SerialMap, final_values

cloudpickle.register_pickle_by_value(sys.modules[__name__])   # for the Dask workers
L_VALUES = [float(v) for v in np.linspace(0.8, 1.2, 12)]
KILLER = L_VALUES[5]


@pytest.fixture(scope="module")
def fmu(build_fmu):
    return str(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "L").path)


def items(marker=None):
    return [({"L": v}, ["J"], 1e-8, None, marker) for v in L_VALUES]


def kills_its_worker(runner, item):
    """L = KILLER ends the worker process, every time (with a marker file: only
    the first time)."""
    parameters, outputs, rtol, path, marker = item
    if parameters["L"] == KILLER:
        if marker is None or not os.path.exists(marker):
            if marker is not None:
                open(marker, "w").close()
            os._exit(3)
    return final_values(runner, (parameters, outputs, rtol, path))


@pytest.fixture(scope="module")
def expected(fmu):
    with SerialMap(fmu) as m:
        return m.map(final_values, [i[:4] for i in items()])


def test_process_pool_reports_the_item_that_kills_its_worker(fmu, expected):
    with ProcessMap(fmu, workers=2, retries=1) as m:
        out = m.map(kills_its_worker, items())
        k = L_VALUES.index(KILLER)
        assert "error" in out[k] and "worker process died" in out[k]["error"], out[k]
        assert out[:k] + out[k + 1:] == expected[:k] + expected[k + 1:]
        assert m.lost_workers >= 2            # the sweep, then the item alone, twice
        # the rebuilt pool goes on working
        assert m.map(final_values, [i[:4] for i in items()]) == expected


def test_process_pool_reruns_an_item_whose_worker_died_once(fmu, expected, tmp_path):
    with ProcessMap(fmu, workers=2) as m:
        out = m.map(kills_its_worker, items(str(tmp_path / "died-once")))
    assert out == expected


@pytest.fixture
def nanny_cluster(tmp_path, monkeypatch):
    """Two workers under nannies (which restart a killed worker); the scheduler
    gives a task up after one worker it killed."""
    from test_optimizer_parallel import Cluster
    monkeypatch.setenv("DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES", "1")
    monkeypatch.setattr(Cluster, "__init__", _nanny_init)
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def _nanny_init(self, tmp_path, n_workers=2):
    import json
    import subprocess
    from conftest import ROOT
    self.file = tmp_path / "scheduler.json"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests"),
                                                       str(ROOT / "tests" / "optimizer")]))
    self.scheduler = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
         "--port", "0", "--no-dashboard", "--scheduler-file", str(self.file)],
        env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    self._wait(lambda: self.file.exists() and self.file.stat().st_size > 0, "scheduler")
    self.address = json.loads(self.file.read_text())["address"]
    self.workers = [subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(self.file),
         "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"],
        env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for _ in range(n_workers)]


def test_dask_reports_the_task_that_kills_its_workers(fmu, expected, nanny_cluster):
    pytest.importorskip("distributed")
    with DaskMap(fmu, nanny_cluster.address) as m:
        nanny_cluster.wait_for_workers(m.client, 2)
        t0 = time.perf_counter()
        out = m.map(kills_its_worker, items())
        seconds = time.perf_counter() - t0
    k = L_VALUES.index(KILLER)
    assert "error" in out[k] and "killed" in out[k]["error"], out[k]
    assert out[:k] + out[k + 1:] == expected[:k] + expected[k + 1:]
    assert seconds < 60
