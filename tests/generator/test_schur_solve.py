"""The generated sparse KKT solves (generator/schur_c.py, with the condition
check of runtime/kkt.c), compiled on their own for constraint Jacobians shaped
like a planar mechanism's and checked against numpy: the solution of the KKT
system, the reciprocal condition estimate against the true one, and the
refusal of (nearly) dependent or non-finite constraints."""
import ctypes
import shutil
import subprocess
from types import SimpleNamespace

import numpy as np
import pytest
import sympy as sp

from codesign.generator.codegen_c import ccode
from codesign.generator.schur_c import KKT_MIN_RCOND, SchurSolve

RUNTIME = __import__("pathlib").Path(__file__).resolve().parents[2] / "generator" / "runtime"
D_P = ctypes.POINTER(ctypes.c_double)


def _mechanism_like(rng, bodies, m):
    """Each row touches the three coordinates of two bodies (generic values:
    full rank); diagonal masses and inertias."""
    n = 3 * bodies
    Phi = np.zeros((m, n))
    for i in range(m):
        for b in rng.choice(bodies, size=2, replace=False):
            Phi[i, 3 * b:3 * b + 3] = rng.normal(size=3)
    return Phi, rng.uniform(0.1, 10.0, size=n)


class Compiled:
    """The generated factor and solve for this Phi and M, with the numbers
    written in as the model's stage 0 would compute them."""

    def __init__(self, Phi, Mdiag, workdir):
        m, n = Phi.shape
        K = sp.zeros(n + m, n + m)
        for k in range(n):
            K[k, k] = sp.Float(Mdiag[k], 17)
        for i, k in zip(*np.nonzero(Phi)):
            K[n + i, k] = K[k, n + i] = sp.Float(Phi[i, k], 17)
        for i, k in zip(*np.nonzero(~np.isfinite(Phi))):
            K[n + i, k] = K[k, n + i] = sp.nan
        self.solver = SchurSolve(SimpleNamespace(kkt_blocks=(n, m), system_matrix=K), sp.sympify)
        self.n, self.m = n, m
        src = ["#include <math.h>", "#include <stddef.h>", '#include "model_interface.h"']
        src += self.solver.file_scope_lines()
        src += ["int run(double *A, double *r, int nrhs, double *rcond, double norm1, "
                "double *estimate) {"]
        src += self.solver.declarations()
        src += [f"    {target} = {'NAN' if v is sp.nan else ccode(v)};"
                for target, v in self.solver.matrix_targets]
        src += ["    int info = kkt_factor(S, kkt_scale, kkt_tmp, &kkt_rcond);",
                "    *rcond = kkt_rcond;",
                "    if (info >= 0) return kkt_order[info];   /* the constraint, as numbered in Phi */",
                "    kkt_solve(Minv, Phi, S, kkt_scale, r, nrhs);",
                "    double e;   /* Hager's estimate itself, whether the bound cleared it or not */",
                f"    kkt_condition_check({m}, S, kkt_solve_scaled, norm1, 0.0, kkt_tmp, &e);",
                "    *estimate = e;",
                "    return -1;", "}"]
        c = workdir / "schur.c"
        c.write_text("\n".join(src) + "\n")
        lib = workdir / "libschur.so"
        cc = shutil.which("cc") or shutil.which("gcc")
        subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC", "-shared",
                        f"-I{RUNTIME}", str(c), str(RUNTIME / "kkt.c"), "-o", str(lib), "-lm"],
                       check=True)
        self.so = ctypes.CDLL(str(lib))
        self.so.run.restype = ctypes.c_int
        self.so.run.argtypes = [D_P, D_P, ctypes.c_int, D_P, ctypes.c_double, D_P]
        self.norm1 = np.linalg.norm(_scaled(Phi, Mdiag), 1)

    def solve(self, R):
        """(constraint named or None, rcond reported, solution) for the columns
        of R; self.estimate: Hager's estimate of the reciprocal condition."""
        A = np.zeros((self.n + self.m) ** 2)
        X = np.ascontiguousarray(R.T, dtype=float)
        rcond, estimate = ctypes.c_double(), ctypes.c_double()
        info = self.so.run(A.ctypes.data_as(D_P), X.ctypes.data_as(D_P), X.shape[0],
                           ctypes.byref(rcond), self.norm1, ctypes.byref(estimate))
        self.estimate = estimate.value
        return (info if info >= 0 else None), rcond.value, X.T


@pytest.fixture
def compiled(tmp_path):
    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler")
    return lambda Phi, Mdiag: Compiled(Phi, Mdiag, tmp_path)


def _scaled(Phi, Mdiag):
    S = Phi @ np.diag(1.0 / Mdiag) @ Phi.T
    d = 1.0 / np.sqrt(np.diag(S))
    return S * np.outer(d, d)


def _scaled_rcond(Phi, Mdiag):
    St = _scaled(Phi, Mdiag)
    return 1.0 / (np.linalg.norm(St, 1) * np.linalg.norm(np.linalg.inv(St), 1))


def _comparison_bound(P):
    """||L^-1||_inf ||L^-1||_1 / min d for P = L diag(d) L^T, from |L^-1| <= M(L)^-1."""
    m = len(P)
    A, L = P.copy(), np.eye(m)
    for k in range(m):
        L[k + 1:, k] = A[k + 1:, k] / A[k, k]
        A[k + 1:, k + 1:] -= np.outer(L[k + 1:, k], A[k, k + 1:])
    d = np.diag(A)
    Minv = np.linalg.inv(2 * np.eye(m) - np.abs(L))
    return np.abs(Minv).sum(axis=1).max() * np.abs(Minv).sum(axis=0).max() / d.min()


@pytest.mark.parametrize("seed", range(4))
def test_kkt_solve_matches_numpy_and_the_condition_estimate_is_close(compiled, seed):
    rng = np.random.default_rng(seed)
    Phi, Mdiag = _mechanism_like(rng, bodies=8, m=14)
    m, n = Phi.shape
    K = np.block([[np.diag(Mdiag), Phi.T], [Phi, np.zeros((m, m))]])
    R = rng.normal(size=(n + m, 7))
    c = compiled(Phi, Mdiag)
    worst, rcond, X = c.solve(R)
    assert worst is None
    assert np.allclose(X, np.linalg.solve(K, R), rtol=1e-10, atol=1e-10)
    # Hager's estimate of ||S~^-1|| is a lower bound, and in practice within 3x
    true = _scaled_rcond(Phi, Mdiag)
    assert true * (1 - 1e-9) <= c.estimate <= 3.0 * true
    # the cheap bound that skips it is an upper bound of ||S~^-1||; where it
    # clears the check, the reported value is the rigorous lower bound from it
    order = list(c.solver.plan.order)
    St = _scaled(Phi, Mdiag)
    bound = _comparison_bound(St[np.ix_(order, order)])
    assert bound >= np.linalg.norm(np.linalg.inv(St), 1) * (1 - 1e-9)
    if c.norm1 * bound * KKT_MIN_RCOND <= 1.0:
        assert rcond == pytest.approx(1.0 / (c.norm1 * bound), rel=1e-9)
    else:
        assert rcond == c.estimate


def test_dependent_constraints_are_refused_and_named(compiled):
    rng = np.random.default_rng(7)
    Phi, Mdiag = _mechanism_like(rng, bodies=8, m=14)
    # constraint 5 nearly a combination of 3 and 9 (on the bodies they touch)
    Phi[5] = Phi[3] - 0.5 * Phi[9] + 1e-10 * rng.normal(size=Phi.shape[1]) * (Phi[3] != 0)
    worst, rcond, _ = compiled(Phi, Mdiag).solve(np.zeros((Phi.shape[0] + Phi.shape[1], 1)))
    assert rcond < KKT_MIN_RCOND and _scaled_rcond(Phi, Mdiag) < KKT_MIN_RCOND
    assert worst in (3, 5, 9)


def test_well_conditioned_but_close_to_the_bound_is_accepted(compiled):
    rng = np.random.default_rng(11)
    Phi, Mdiag = _mechanism_like(rng, bodies=6, m=10)
    Phi[4] = Phi[2] + 1e-2 * rng.normal(size=Phi.shape[1]) * (Phi[2] != 0)
    assert _scaled_rcond(Phi, Mdiag) > 10 * KKT_MIN_RCOND
    worst, rcond, _ = compiled(Phi, Mdiag).solve(np.zeros((Phi.shape[0] + Phi.shape[1], 1)))
    assert worst is None and rcond > KKT_MIN_RCOND


def test_a_non_finite_entry_is_refused(compiled):
    rng = np.random.default_rng(8)
    Phi, Mdiag = _mechanism_like(rng, bodies=4, m=6)
    Phi[2, np.flatnonzero(Phi[2])[0]] = np.nan
    worst, _, _ = compiled(Phi, Mdiag).solve(np.zeros((Phi.shape[0] + Phi.shape[1], 1)))
    assert worst is not None
