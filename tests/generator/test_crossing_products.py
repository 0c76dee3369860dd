"""The crossing check's C = Phi_q(t) Phi_q(t0)^T, written as sums over the
structural nonzeros two rows share (codegen_c._crossing_products), against
the dense product of matrices with that pattern."""
import re

import numpy as np
import pytest

from codesign.generator.codegen_c import _crossing_products


@pytest.mark.parametrize("n, m, density, seed", [(24, 16, 0.15, 0), (5, 4, 0.6, 1),
                                                 (9, 6, 1.0, 2), (7, 3, 0.05, 3)])
def test_products_equal_the_dense_product(n, m, density, seed):
    rng = np.random.default_rng(seed)
    mask = rng.random((m, n)) < density
    mask[0, :] = False                    # a row without nonzeros: its entries stay 0
    pattern = [(r, c) for r in range(m) for c in range(n) if mask[r, c]]
    phi_q = np.where(mask, rng.standard_normal((m, n)), 0.0)
    old = np.where(mask, rng.standard_normal((m, n)), 0.0)
    C = np.zeros(m * m)
    flat_phi_q, flat_old = phi_q.ravel(), old.ravel()
    for line in _crossing_products(n, m, pattern):
        target, terms = re.fullmatch(r"\s*C\[(\d+)\] = (.*);", line).groups()
        total = 0.0
        for a, b in re.findall(r"phi_q\[(\d+)\]\*old\[(\d+)\]", terms):
            total += flat_phi_q[int(a)] * flat_old[int(b)]
        C[int(target)] = total
    np.testing.assert_allclose(C.reshape(m, m), phi_q @ old.T, rtol=1e-13, atol=1e-14)
    # only pairs of rows that share a column are written
    shared = mask.astype(int) @ mask.T.astype(int)
    assert len(_crossing_products(n, m, pattern)) == int(np.count_nonzero(shared))


def _run_elimination(lines, C):
    """Execute _crossing_elimination's statements on C (flat, in place): 1 if
    they reach the end, 0 where one returns."""
    diagonal = None
    for line in lines:
        line = line.strip()
        if line.startswith("const double diagonal"):
            diagonal = [C[int(a)] for a in re.findall(r"C\[(\d+)\]", line)]
        elif line == "double l;":
            continue
        elif line.startswith("if"):
            a, share, k = re.fullmatch(
                r"if \(!\(C\[(\d+)\] > (\S+) \* fabs\(diagonal\[(\d+)\]\)\)\) return 0;",
                line).groups()
            if not C[int(a)] > float(share) * abs(diagonal[int(k)]):
                return 0
        elif line.startswith("l = "):
            a, b = re.fullmatch(r"l = C\[(\d+)\] / C\[(\d+)\];", line).groups()
            l = C[int(a)] / C[int(b)]
        else:
            a, b = re.fullmatch(r"C\[(\d+)\] -= l \* C\[(\d+)\];", line).groups()
            C[int(a)] -= l * C[int(b)]
    return 1


@pytest.mark.parametrize("seed", range(4))
def test_the_unpivoted_lu_keeps_a_step_and_refuses_a_turn(seed):
    from codesign.generator.codegen_c import _crossing_elimination
    rng = np.random.default_rng(seed)
    m, n = 14, 20
    mask = rng.random((m, n)) < 0.15
    mask[np.arange(m), rng.permutation(n)[:m]] = True      # every row has a nonzero
    pattern = [(r, c) for r in range(m) for c in range(n) if mask[r, c]]
    lines = _crossing_elimination(m, pattern)
    assert lines is not None
    old = np.where(mask, rng.standard_normal((m, n)), 0.0)
    step = old + np.where(mask, 1e-3 * rng.standard_normal((m, n)), 0.0)
    C = (step @ old.T).ravel()
    assert _run_elimination(lines, C.copy()) == 1 and np.linalg.det(step @ old.T) > 0
    turned = step.copy()
    turned[rng.integers(m)] *= -1.0                          # det C < 0
    assert np.linalg.det(turned @ old.T) < 0
    assert _run_elimination(lines, (turned @ old.T).ravel()) == 0
    # where it keeps a step its pivots are those of an LU of C in some symmetric
    # order: their product is det C
    C = (step @ old.T).ravel()
    ids = [int(re.search(r"C\[(\d+)\]", line).group(1)) for line in lines
           if line.strip().startswith("if")]
    _run_elimination(lines, C)
    assert np.prod(C[ids]) == pytest.approx(np.linalg.det(step @ old.T), rel=1e-9)
