"""The minimal form's LU of B = Phi_q[:, dependent] on a pivot sequence fixed
at generation time: the plan (elimination.threshold_lu_plan) against a dense
numeric LU in its order, and the written-out C (codegen_c._emit_dependent_lu),
compiled, against numpy's solve; where the fixed sequence is unsafe the C must
say so (0), so that the runtime takes the dense pivoted LU instead."""
import ctypes
import subprocess
from types import SimpleNamespace

import numpy as np
import pytest

from codesign.generator.build import find_c_compiler
from codesign.generator.codegen_c import DEPENDENT_LU_RUN_THRESHOLD, _emit_dependent_lu
from codesign.generator.elimination import threshold_lu_plan


def _random_sparse(m, rng, extra=2):
    """A nonsingular sparse m x m matrix and its pattern: a permuted diagonal
    (so there is a full matching) plus `extra` entries per row."""
    perm = rng.permutation(m)
    pattern = {(i, int(perm[i])) for i in range(m)}
    pattern |= {(int(i), int(j)) for i, j in rng.integers(0, m, size=(extra * m, 2))}
    A = np.zeros((m, m))
    for i, j in pattern:
        A[i, j] = rng.uniform(0.5, 2.0) * rng.choice([-1.0, 1.0])
    for i in range(m):
        A[i, perm[i]] += 3.0 * np.sign(A[i, perm[i]])   # a clear matching: nonsingular
    return A, sorted(pattern)


def _lu_in_order(A, plan):
    """Unpivoted dense LU of A permuted to the plan's order: (L, U)."""
    P = A[np.ix_(plan.rows, plan.cols)].copy()
    m = len(P)
    L = np.eye(m)
    for k in range(m):
        L[k + 1:, k] = P[k + 1:, k] / P[k, k]
        P[k + 1:, k:] -= np.outer(L[k + 1:, k], P[k, k:])
    return L, np.triu(P)


@pytest.mark.parametrize("seed", range(8))
def test_the_plan_factors_the_matrix_on_its_pattern(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(3, 25))
    A, pattern = _random_sparse(m, rng)
    plan = threshold_lu_plan(A, pattern, 0.1)
    assert sorted(plan.rows) == list(range(m)) and sorted(plan.cols) == list(range(m))
    L, U = _lu_in_order(A, plan)
    np.testing.assert_allclose(L @ U, A[np.ix_(plan.rows, plan.cols)], atol=1e-12)
    # every multiplier within the threshold at the sample it was chosen from
    assert np.max(np.abs(np.tril(L, -1))) <= 1 / 0.1 + 1e-12
    # every nonzero of the factors lies in the plan's pattern (with its fill)
    allowed = np.eye(m, dtype=bool)
    for k, (below, right) in enumerate(plan.steps):
        assert all(i > k for i in below) and all(j > k for j in right)
        allowed[list(below), k] = True
        allowed[k, list(right)] = True
        for i in below:
            allowed[i, list(right)] = True
    assert not np.any((np.abs(L - np.eye(m)) > 1e-14) & ~allowed)
    assert not np.any((np.abs(U) > 1e-14) & ~allowed)
    assert plan.updates == sum(len(b) * len(r) for b, r in plan.steps)


def test_the_plan_avoids_fill_a_natural_order_makes():
    # an arrow: row and column 0 couple everything; in natural order the first
    # pivot fills the whole matrix; Markowitz takes it among the last two
    m = 8
    A = np.eye(m) * 4.0
    A[0, :] = A[:, 0] = 1.0
    A[0, 0] = 10.0
    pattern = [(i, j) for i in range(m) for j in range(m) if A[i, j] != 0.0]
    plan = threshold_lu_plan(A, pattern, 0.1)
    assert plan.updates == m - 1          # natural order: (m - 1)^2
    assert 0 in plan.rows[-2:] and 0 in plan.cols[-2:]   # among the last two


def test_a_singular_sample_has_no_plan():
    A = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    pattern = [(0, 0), (0, 1), (2, 1), (2, 2)]
    assert threshold_lu_plan(A, pattern, 0.1) is None


class CompiledLU:
    """_emit_dependent_lu's C for B = Phi_q[:, dependent] (Phi_q m x n with
    independent columns `independent`), compiled into a small library."""

    def __init__(self, tmp_path, phi_q, pattern, independent):
        m, n = phi_q.shape
        cons = SimpleNamespace(independent=independent, jacobian_sample=phi_q.tolist())
        lines = []
        assert _emit_dependent_lu(lines, n, m, cons, pattern)
        src = tmp_path / "dependent_lu.c"
        src.write_text("#include <math.h>\n" + "\n".join(lines).replace("static ", "") + "\n")
        lib = tmp_path / "dependent_lu.so"
        subprocess.run([find_c_compiler(), "-O2", "-shared", "-fPIC", str(src), "-o", str(lib),
                        "-lm"], check=True, capture_output=True)
        self.lib = ctypes.CDLL(str(lib))
        self.m, self.n = m, n
        self.dependent = [j for j in range(n) if j not in independent]

    def factor(self, phi_q):
        self.F = np.zeros(self.m * self.m)
        return self.lib.dependent_factor(_ptr(np.ascontiguousarray(phi_q.ravel())), _ptr(self.F))

    def solve(self, rhs_columns):
        b = np.ascontiguousarray(np.asarray(rhs_columns, dtype=float).T.ravel())
        self.lib.dependent_solve(_ptr(self.F), _ptr(b), ctypes.c_int(rhs_columns.shape[1]))
        return b.reshape(rhs_columns.shape[1], self.m).T


def _ptr(a):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    rng = np.random.default_rng(11)
    m, n = 12, 15
    B, pattern = _random_sparse(m, rng)
    independent = [3, 7, 14]
    dependent = [j for j in range(n) if j not in independent]
    phi_q = np.zeros((m, n))
    phi_q[:, dependent] = B
    full_pattern = [(r, dependent[c]) for r, c in pattern]
    for r in range(m):                       # the independent columns: any entries
        for j in independent:
            phi_q[r, j] = rng.standard_normal()
            full_pattern.append((r, j))
    return CompiledLU(tmp_path_factory.mktemp("lu"), phi_q, sorted(full_pattern),
                      independent), phi_q, pattern


def test_the_written_out_lu_solves_like_numpy(compiled):
    lu, phi_q, pattern = compiled
    rng = np.random.default_rng(3)
    for _ in range(5):
        # poses near the sample: the same pattern, values moved by up to 20 %
        moved = phi_q * (1.0 + 0.2 * rng.uniform(-1.0, 1.0, phi_q.shape))
        assert lu.factor(moved) == 1
        rhs = rng.standard_normal((lu.m, 4))
        B = moved[:, lu.dependent]
        np.testing.assert_allclose(lu.solve(rhs), np.linalg.solve(B, rhs), rtol=1e-11,
                                   atol=1e-12)


def test_an_unsafe_pivot_hands_over_to_the_dense_lu(compiled):
    lu, phi_q, _ = compiled
    plan = threshold_lu_plan(phi_q[:, lu.dependent], compiled[2], 0.1)
    # the first pivot with a multiplier below it, shrunk until that multiplier
    # exceeds what the run-time threshold allows
    k = next(k for k, (below, _) in enumerate(plan.steps) if below)
    r, c = plan.rows[k], lu.dependent[plan.cols[k]]
    shrunk = phi_q.copy()
    shrunk[r, c] *= 0.5 * DEPENDENT_LU_RUN_THRESHOLD
    assert lu.factor(phi_q) == 1
    assert lu.factor(shrunk) == 0
    zero = phi_q.copy()
    zero[r, c] = 0.0
    assert lu.factor(zero) == 0
    for bad in (np.nan, np.inf):
        poisoned = phi_q.copy()
        poisoned[plan.rows[-1], lu.dependent[plan.cols[-1]]] = bad
        assert lu.factor(poisoned) == 0
    # pivots a threshold accepts but below 1e-12 of B's largest entry: nearly
    # singular, the dense LU's call (which reports the singularity)
    scaled = phi_q.copy()
    scaled[:, lu.dependent] *= 1e-13
    r0, c0 = compiled[2][0]
    scaled[r0, lu.dependent[c0]] = 1.0
    assert lu.factor(scaled) == 0
