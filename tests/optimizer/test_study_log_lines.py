"""The study's report says what happened (issue 29): a peak that rose from a start
outside the constraints is "higher", not a negative "% lower"; a front solved one
chain at a time says it keeps one worker busy, not the pool's size.

On the chain of two links (tests/chain_case.py): P-opt cut to 4 iterations, then an
S-opt from the nominal design, which violates l1 + l2 >= 2.5, and a one-chain front
on the study's two-process pool."""
import re

import pytest

from chain_case import CHAIN, write_study
from codesign.optimizer.study import load_study, run_study

STAGES = """
    [[stage]]
    name = "popt"
    type = "popt"
    maxiter = 4
    [[stage]]
    name = "sopt"
    type = "sopt"
    reference = "popt"
    start = "nominal"
    margin = 0.0
    maxiter = 6
    [[stage]]
    name = "pareto"
    type = "pareto"
    reference = "popt"
    front = "sensitivity"
    margins = [0.05]
    chains = 1
    maxiter = 3
    """


@pytest.fixture(scope="module")
def chain_run(build_fmu, tmp_path_factory):
    folder = tmp_path_factory.mktemp("log_lines")
    path = write_study(folder, build_fmu(CHAIN, "n2").path, STAGES)     # [parallel] workers = 2
    lines = []
    results, *_ = run_study(load_study(path), folder / "out", log=lines.append)
    return results, lines


def test_a_peak_that_rose_is_reported_higher(chain_run):
    results, lines = chain_run
    entry = results["sopt"]
    before, after = entry["max_sensitivity_before"], entry["max_sensitivity_of_stage"]
    assert after > before            # the start was outside the constraints: the case at issue
    line = next(line for line in lines if line.startswith("S-opt: peak sensitivity"))
    assert f"({100 * (after / before - 1):.2f} % higher)" in line, line
    assert not re.search(r"-[\d.]+ % lower", line)


def test_a_one_chain_front_names_the_one_worker_it_keeps_busy(chain_run):
    _, lines = chain_run
    line = next(line for line in lines if "warm-started chain(s) on" in line)
    assert "1 margins in 1 warm-started chain(s) on 1 worker(s) (of 2:" in line, line
