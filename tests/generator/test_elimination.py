"""The symbolic factor analysis of the KKT Schur complement
(generator/elimination.py): the predicted pattern of L holds every nonzero
a numeric factorization in that order produces, and the order avoids fill
where a natural order would not."""
import numpy as np
import pytest

from codesign.generator.elimination import minimum_degree_plan


def _ldl_lower(S):
    """Unpivoted L of S = L diag(d) L^T (dense, for reference)."""
    m = len(S)
    A = S.copy()
    L = np.eye(m)
    for k in range(m):
        L[k + 1:, k] = A[k + 1:, k] / A[k, k]
        A[k + 1:, k + 1:] -= np.outer(L[k + 1:, k], A[k, k + 1:])
    return L


def _random_spd(pattern, m, rng):
    S = np.zeros((m, m))
    for i, j in pattern:
        S[i, j] = S[j, i] = rng.uniform(-1.0, 1.0)
    S += np.diag(np.abs(S).sum(axis=1) + 1.0)   # diagonally dominant: SPD
    return S


@pytest.mark.parametrize("seed", range(6))
def test_the_plan_holds_every_nonzero_of_the_numeric_factor(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(5, 30))
    pattern = {(int(i), int(j)) for i, j in rng.integers(0, m, size=(2 * m, 2)) if i != j}
    plan = minimum_degree_plan(m, pattern)
    assert sorted(plan.order) == list(range(m))
    S = _random_spd(pattern, m, rng)
    P = S[np.ix_(plan.order, plan.order)]
    L = _ldl_lower(P)
    allowed = np.eye(m, dtype=bool)
    for k, rows in enumerate(plan.columns):
        assert all(r > k for r in rows) and list(rows) == sorted(rows)
        allowed[list(rows), k] = True
    assert np.all(L[~allowed] == 0.0)


def test_minimum_degree_eliminates_the_hub_of_an_arrow_last():
    # constraint 0 couples to all others (e.g. a base body every joint touches):
    # eliminated first it fills the whole factor, eliminated last nothing fills
    m = 12
    pattern = [(0, j) for j in range(1, m)]
    plan = minimum_degree_plan(m, pattern)
    assert plan.order.index(0) >= m - 2   # with the last leaf, the two tie at degree 1
    assert plan.factor_nonzeros == m - 1
    natural_fill = (m - 1) * (m - 2) // 2 + (m - 1)
    assert plan.factor_nonzeros < natural_fill


def test_a_chain_has_no_fill():
    m = 20
    plan = minimum_degree_plan(m, [(i, i + 1) for i in range(m - 1)])
    assert plan.factor_nonzeros == m - 1


def test_the_same_structure_gives_the_same_plan():
    pattern = [(0, 3), (3, 1), (1, 2), (2, 0), (4, 0)]
    assert minimum_degree_plan(5, pattern) == minimum_degree_plan(5, list(reversed(pattern)))


def test_an_entry_outside_the_matrix_is_refused():
    with pytest.raises(ValueError, match=r"\(0, 5\) is outside a 5 x 5"):
        minimum_degree_plan(5, [(0, 5)])
