"""Fronts without dominated points, and statuses that agree with independent checks.

On the chain of two links (tests/chain_case.py): the cost-against-peak-
sensitivity front of P-opt's design has, solved chain by chain, points beaten
in both objectives by a neighbour (its optimiser ends in a worse local
optimum); after the stage no point is dominated by another (checked here with
the values recomputed by plain fmpy) and every point is converged.  A stage's
"converged" P-opt satisfies the KKT conditions by central differences of plain
fmpy simulations; a P-opt cut to two iterations is "iteration limit" and
violates them by the same check.
"""
import json

import numpy as np
import pytest

from chain_case import CHAIN, cost, peak_sensitivity, write_study
from codesign.optimizer.study import load_study, run_study
from codesign.optimizer.study.stages import dominated_points

FRONT = """
    [[stage]]
    name = "popt"
    type = "popt"
    [[stage]]
    name = "pareto"
    type = "pareto"
    reference = "popt"
    front = "sensitivity"
    margins = [0.01, 0.02, 0.05, 0.1, 0.2]
    """


@pytest.fixture(scope="module")
def chain(build_fmu):
    return build_fmu(CHAIN, "n2").path


@pytest.fixture(scope="module")
def front_run(chain, tmp_path_factory):
    folder = tmp_path_factory.mktemp("front")
    path = write_study(folder, chain, FRONT)
    lines = []
    results, *_ = run_study(load_study(path), folder / "out", log=lines.append)
    return results, lines, folder / "out"


def point(margin, cost_, value, tol=1e-6):
    return {"margin": margin, "cost_limit": 1 + margin, "cost": cost_, "value": value,
            "termination": {"feasibility_threshold": tol}}


def test_dominated_points_need_both_objectives_worse_beyond_the_threshold():
    front = [point(0.01, 1.01, 5.6), point(0.05, 1.02, 5.2), point(0.1, 1.10, 5.7),
             point(0.2, 1.2, 5.2 * (1 + 1e-7))]
    # 0.1 is worse than 0.05 in both; 0.2 is worse in cost but not in value beyond 1e-6
    assert dominated_points(front, "sensitivity") == {2: 1}
    # read as a tolerance front (a band is maximised), other points are beaten
    assert dominated_points(front, "tolerance") == {1: 0, 3: 2}
    tol = [dict(point(0.01, 1.0, 0.3), cost_limit=1.01), dict(point(0.02, 1.0, 0.2),
                                                               cost_limit=1.02)]
    assert dominated_points(tol, "tolerance") == {1: 0}      # more budget, narrower band
    assert dominated_points([dict(front[2], error="x"), front[1]], "sensitivity") == {}


def test_the_front_has_no_dominated_point_and_every_point_converged(front_run, chain):
    results, lines, out = front_run
    pts = results["pareto"]["points"]
    assert [p["status"] for p in pts] == ["converged"] * 5, [p["message"] for p in pts]
    assert results["pareto"]["status"] == "converged"
    # independently of the optimiser: each point's value recomputed by plain fmpy, then
    # no point beaten in both objectives by another (beyond the simulations' accuracy)
    values = [peak_sensitivity(chain, p["design"]["l1"], p["design"]["l2"]) for p in pts]
    costs = [cost(chain, p["design"]["l1"], p["design"]["l2"]) for p in pts]
    for p, v, c in zip(pts, values, costs):
        assert v == pytest.approx(p["value"], rel=2e-3) and c == pytest.approx(p["cost"],
                                                                               rel=2e-3)
    for i in range(len(pts)):
        for j in range(len(pts)):
            assert not (costs[j] < costs[i] * (1 - 1e-4) and values[j] < values[i] * (1 - 1e-4)), \
                (pts[i]["margin"], pts[j]["margin"])
    # the solve found dominated points first and re-solved them from their neighbours
    assert any("dominated by margin" in line for line in lines), lines
    assert any("resolved_from" in p for p in pts)
    # the CSV keeps every point with its status
    csv = (out / "pareto.csv").read_text().splitlines()
    assert csv[0].split(",")[5] == "status" and all(",converged," in r for r in csv[1:])


def kkt_by_plain_fmpy(chain, design, h=1e-4):
    """The first-order residual of min J s.t. l1 + l2 >= 2.5 at a design, from central
    differences of plain fmpy runs: the gradient's part along the constraint when it is
    active, else the whole gradient, relative to the gradient's size."""
    l1, l2 = design["l1"], design["l2"]
    g = np.array([(cost(chain, l1 + h, l2) - cost(chain, l1 - h, l2)) / (2 * h),
                  (cost(chain, l1, l2 + h) - cost(chain, l1, l2 - h)) / (2 * h)])
    if abs(l1 + l2 - 2.5) < 1e-6:
        normal = np.array([1.0, 1.0]) / np.sqrt(2)
        lam = g @ normal
        assert lam >= 0                            # the constraint pushes, as it must
        g = g - lam * normal
        return float(np.max(np.abs(g)) / abs(lam))
    return float(np.max(np.abs(g)))


def test_a_converged_stage_is_a_kkt_point_and_a_cut_one_is_not(front_run, chain, tmp_path):
    results, _, _ = front_run
    popt = results["popt"]
    assert popt["status"] == "converged"
    assert kkt_by_plain_fmpy(chain, popt["design"]) < 1e-4
    path = write_study(tmp_path / "cut", chain, """
        [[stage]]
        name = "popt"
        type = "popt"
        maxiter = 2
        """)
    cut, *_ = run_study(load_study(path), tmp_path / "cut" / "out", log=lambda line: None)
    cut = cut["popt"]
    assert cut["status"] == "iteration limit", cut["message"]
    assert cut["kkt_residual"] > cut["termination"]["kkt_threshold"]
    assert kkt_by_plain_fmpy(chain, cut["design"]) > 1e-2
    results_json = json.loads((tmp_path / "cut" / "out" / "results.json").read_text())
    assert results_json["popt"]["status"] == "iteration limit"
