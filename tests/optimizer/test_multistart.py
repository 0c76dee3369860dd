"""Multi-start: a design stage with ``starts = N`` looks past the first local optimum.

The chain of two links (fmus/chain.py, variant n2) released along +x, cost the
integral of y_end^2 over 5 s, and the lengths bound by l1 + l2 >= 2.5: P-opt
from the nominal design (l1 = l2 = 1) stops in a local optimum near l1 = 1.34;
along the same constraint a plain scan with fmpy (no part of the optimiser)
finds a lower cost near l1 = 1.78.  ``starts = 8`` finds that one.
"""
import textwrap

import numpy as np
import pytest

from chain_case import CHAIN, cost, write_study
from codesign.optimizer.errors import StudyFileError
from codesign.optimizer.study import load_study, parse_study, run_study


def popt_stage(starts):
    return f"""
        [[stage]]
        name = "popt"
        type = "popt"
        starts = {starts}
        """


@pytest.fixture(scope="module")
def chain(build_fmu):
    return build_fmu(CHAIN, "n2").path


@pytest.fixture(scope="module")
def scan(chain):
    """min over l1 of the cost on l1 + l2 = 2.5, by fmpy alone on a 0.05 m grid, refined."""
    grid = np.arange(0.5, 2.0 + 1e-9, 0.05)
    costs = np.array([cost(chain, l1, 2.5 - l1) for l1 in grid])
    k = int(np.argmin(costs))
    fine = np.linspace(grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)], 21)
    fine_costs = np.array([cost(chain, l1, 2.5 - l1) for l1 in fine])
    j = int(np.argmin(fine_costs))
    return fine[j], fine_costs[j], grid, costs


def run(tmp_path, chain, starts):
    path = write_study(tmp_path / f"starts{starts}", chain, popt_stage(starts))
    results, *_ = run_study(load_study(path), path.parent / "out", log=lambda line: None)
    return results["popt"]


def test_one_start_stops_in_a_local_optimum_and_eight_find_the_scans_best(tmp_path, chain,
                                                                         scan):
    l1_best, cost_best, grid, costs = scan
    # the scan has two valleys along the constraint: a local one, and the global one
    interior = [k for k in range(1, len(grid) - 1) if costs[k] < costs[k - 1]
                and costs[k] < costs[k + 1]]
    assert len(interior) >= 2, costs
    one = run(tmp_path, chain, 1)
    assert one["status"] == "converged", one["message"]
    assert one["cost"] > cost_best * (1 + 5e-3)                  # a worse, local optimum
    assert abs(one["design"]["l1"] - l1_best) > 0.2
    eight = run(tmp_path, chain, 8)
    assert eight["status"] == "converged", eight["message"]
    assert eight["design"]["l1"] == pytest.approx(l1_best, abs=0.01)   # the scan's step
    assert eight["design"]["l1"] + eight["design"]["l2"] == pytest.approx(2.5, abs=1e-8)
    # the optimiser's cost (trapezoid on its own grid) agrees with the scan's
    assert eight["cost"] == pytest.approx(cost_best, rel=2e-3)
    assert eight["cost"] < one["cost"]
    # both optima are listed, the best first, each with its status and the starts that found it
    optima = eight["local_optima"]
    assert len(optima) >= 2 and optima[0]["objective"] <= optima[1]["objective"]
    assert all(o["status"] == "converged" for o in optima[:2])
    found = sorted(k for o in optima for k in o["starts"])
    assert found == list(range(8))
    assert any(abs(o["design"]["l1"] - one["design"]["l1"]) < 1e-3 for o in optima)
    assert len(eight["starts"]) == 8 and eight["starts"][0]["start"] == {"l1": 1.0, "l2": 1.0}
    assert eight["simulations"] >= eight["start_simulations"] > one["simulations"]


@pytest.mark.parametrize("value, message", [
    ("0", "key 'starts' must be at least 1, got 0"),
    ("1000000000", "key 'starts' must be at most 1000 (each start is a whole solve)"),
    ("2.5", "key 'starts' must be an integer"),
])
def test_bad_starts_get_one_clear_line(value, message):
    text = textwrap.dedent(f"""\
        [model]
        fmu = "x.fmu"
        [design]
        l1 = {{}}
        """) + textwrap.dedent(popt_stage(value))
    with pytest.raises(StudyFileError, match=r"\[\[stage\]\] 'popt': " + message.replace(
            "(", r"\(").replace(")", r"\)")) as info:
        parse_study(text, "chain.toml")
    assert "\n" not in str(info.value)
