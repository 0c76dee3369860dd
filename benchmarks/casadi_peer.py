"""CasADi as a peer integrator on the project's own symbolic equations.

The model is the same `FirstOrderSystem` the generator turns into C
(`codesign.generator.closed_loop.build_system`): `A(x,t,p) z = b(x,t,p)`,
`dx/dt = g(x,z,t,p)`.  SymPy expressions are translated to CasADi SX by a
small memoised converter and CasADi's integrators (CVODES, IDAS, fixed-step
RK) integrate the result, in one of two forms:

  sx  everything in SX, `z = casadi.solve(A, b)` formed symbolically; the
      expression grows quickly with the number of unknowns nz (for the chain
      with 8 links a cvodes run with sensitivities takes 20-45 s, so the
      benchmark's sweep takes hours)
  mx  A, b and g as SX Functions and `z = casadi.solve(A, b, linsol)` a
      numeric sparse linear solve in an MX graph (CasADi differentiates
      through it); size linear in the equations
  schur  (multibody models, whose KKT matrix [M Phi^T; Phi 0] has a diagonal
      M) everything in SX, the KKT system solved as the generated C solves
      it: the Schur complement S = Phi M^-1 Phi^T of the mass matrix,
      factored L diag(d) L^T on its structural nonzeros in the same
      fill-reducing order (generator/elimination.py), so the peer's
      right-hand side costs what ours does, and CasADi differentiates it

`form="auto"` picks mx above MX_ABOVE_NZ unknowns, `form="best"` schur for
a multibody model and auto otherwise.  With `jit` CasADi compiles the SX forms' right-hand side (and the
derivatives its integrators ask for) to C with the system compiler: its best
formulation, which the benchmark compares against.
Forward sensitivities come from CasADi itself (the Jacobian of the output
grid with respect to the design variables: forward sensitivity equations
inside the integrator), not from the generator's sensitivity equations.

Scaling, so tolerances mean what they mean for the FMU: states are
integrated as `x / nominal` (CasADi's absolute tolerance is a scalar, the
FMU path uses `rtol * nominal`), design variables as `p / scale`.

The initial state (and its sensitivities dx0/dp) is taken from the FMU after
its initialisation, which for multibody models includes the consistent
assembly: both paths start from the same point, and the peer differentiates
`x0(p) = x0 + S0 (p - p0)`.

CasADi is optional (the `bench` extra); `available()` says whether it can be
imported.
"""
from __future__ import annotations

import functools
import os
import tempfile
import time

import numpy as np
import sympy as sp

try:   # optional peer
    import casadi as ca
except ImportError:   # pragma: no cover - exercised when casadi is absent
    ca = None


def available():
    return ca is not None


# form="auto" uses MX above this many unknowns z.  Measured (sum of the warm run
# times over the quick modes: cvodes 1e-4/1e-6/1e-8 without sensitivities, fsens
# and augmented, rk4 100/400 steps, idas 1e-6), SX time / MX time: nz 1 (Lagrangian
# double slider) 0.57, nz 5 (chain of 1 link) 0.9, nz 9 (multibody double slider)
# 2.8, nz 10 (chain n2) 2.7, nz 17 (slider-crank) 6.8, nz 20 (chain n4) 11: the
# symbolic solve loses from about nz 6 on.  Per cvodes run at 1e-6 (states only /
# fsens / augmented): nz 40 (chain n8) 26x / 120x / 22x slower than MX, nz 47
# (loader) 11x / 40x (augmented not measured).
MX_ABOVE_NZ = 6
# the MX form's linear solver: CasADi's sparse QR.  Of the plugins that work in
# cvodes with derivatives it was fastest or within 15 % of the fastest on every
# model (nz 9..47); csparse is as fast from nz 40 on, lapacklu (dense) is up to 2x
# slower at nz 20..40, ldl fails on the indefinite multibody matrices (zero pivots).
MX_LINSOL = "qr"

_FUNCTIONS = None


def _functions():
    global _FUNCTIONS
    if _FUNCTIONS is None:
        _FUNCTIONS = {
            sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
            sp.asin: ca.asin, sp.acos: ca.acos, sp.atan: ca.atan, sp.sinh: ca.sinh,
            sp.cosh: ca.cosh, sp.tanh: ca.tanh, sp.Abs: ca.fabs, sp.sign: ca.sign,
            sp.atan2: ca.atan2,
        }
    return _FUNCTIONS


def to_casadi(expr, env, cache=None):
    """SymPy expression -> CasADi expression; `env` maps symbols to CasADi values.

    Memoised on the (hashable) SymPy node, so shared subexpressions are
    translated once; iterative (explicit stack), so deep trees do not hit
    Python's recursion limit."""
    cache = {} if cache is None else cache
    fns = _functions()
    stack = [expr]
    while stack:
        e = stack[-1]
        if e in cache:
            stack.pop()
            continue
        if e.is_Symbol:
            if e not in env:
                raise KeyError(f"symbol {e} has no CasADi value")
            cache[e] = env[e]
            stack.pop()
            continue
        if e.is_Number or e in (sp.pi, sp.E):
            cache[e] = float(e)
            stack.pop()
            continue
        if isinstance(e, sp.Piecewise):
            kids = [a for pair in e.args for a in pair if not isinstance(a, sp.logic.boolalg.BooleanAtom)]
        else:
            kids = list(e.args)
        pending = [k for k in kids if k not in cache]
        if pending:
            stack.extend(pending)
            continue
        stack.pop()
        cache[e] = _combine(e, cache, fns)
    return cache[expr]


_FOLDS = None


def _folds():
    """n-ary SymPy nodes as left folds of a binary CasADi operation."""
    global _FOLDS
    if _FOLDS is None:
        _FOLDS = {sp.Add: lambda x, y: x + y, sp.Mul: lambda x, y: x * y,
                  sp.And: ca.logic_and, sp.Or: ca.logic_or, sp.Min: ca.fmin, sp.Max: ca.fmax}
    return _FOLDS


def _combine(e, cache, fns):
    a = [cache.get(x) for x in e.args] if not isinstance(e, sp.Piecewise) else None
    fold = _folds().get(e.func)
    if fold is not None:
        return functools.reduce(fold, a)
    if isinstance(e, sp.Pow):
        base, exp = e.args
        if exp == sp.Rational(1, 2):
            return ca.sqrt(a[0])
        if exp.is_Integer and int(exp) == -1:
            return 1.0 / a[0]
        if exp.is_Integer and 2 <= int(exp) <= 4:
            out = a[0]
            for _ in range(int(exp) - 1):
                out = out * a[0]
            return out
        return a[0] ** a[1]
    if isinstance(e, sp.Piecewise):
        # Piecewise((v1, c1), (v2, c2), ..., (vn, True)) -> nested if_else
        pairs = list(e.args)
        out = cache[pairs[-1][0]]
        if pairs[-1][1] is not sp.true:
            out = ca.if_else(cache[pairs[-1][1]], out, float("nan"))
        for value, cond in reversed(pairs[:-1]):
            out = ca.if_else(cache[cond], cache[value], out)
        return out
    if isinstance(e, sp.StrictLessThan):
        return a[0] < a[1]
    if isinstance(e, sp.LessThan):
        return a[0] <= a[1]
    if isinstance(e, sp.StrictGreaterThan):
        return a[0] > a[1]
    if isinstance(e, sp.GreaterThan):
        return a[0] >= a[1]
    if e.func in fns:
        return fns[e.func](*a)
    raise NotImplementedError(f"no CasADi translation for {e.func.__name__}")


class CasadiPeer:
    """The project's closed-loop equations as a CasADi ODE.

    model: a generator model (from `codesign.generator.loading.load_model`)
    x0, s0: the FMU's initial model states and their sensitivities
            (n_states, and n_states x n_design, FMU order)
    parameters: FMU parameter values that differ from the model's start values
    form: "sx" (symbolic solve), "mx" (numeric solve in MX), "schur" (the KKT
          system through the Schur complement of the mass matrix, in SX) or
          "auto" (mx above MX_ABOVE_NZ unknowns) or "best" (schur for a
          multibody model, else auto); `self.form` says which was built
    linsol: the MX form's CasADi linear solver plugin (default MX_LINSOL)
    jit: have CasADi compile the SX forms' right-hand side to C (JIT_OPTIONS)
    """

    def __init__(self, model, x0, s0, parameters=None, form="sx", linsol=None, jit=False):
        if ca is None:
            raise RuntimeError("casadi is not installed (pip install '.[bench]')")
        from codesign.generator.closed_loop import build_system
        t_build = time.perf_counter()
        system = build_system(model)
        parameters = dict(parameters or {})
        self.system = system
        self.state_names = [s.name for s in system.states]
        self.design = [p for p in system.parameters if p.is_design_variable]
        self.design_names = [p.name for p in self.design]
        nx, npar = len(system.states), len(self.design)
        self.nominal = np.array([float(s.nominal) for s in system.states])
        self.pscale = np.array([float(p.scale) for p in self.design])
        self.p0 = np.array([float(parameters.get(p.name, p.value)) for p in self.design])
        self.x0 = np.asarray(x0, dtype=float)
        self.s0 = np.asarray(s0, dtype=float).reshape(nx, npar)

        xs = ca.SX.sym("xs", nx)          # scaled states x / nominal
        ps = ca.SX.sym("ps", npar)        # scaled design variables p / scale
        t = ca.SX.sym("t")
        env = {system.time: t}
        for i, s in enumerate(system.states):
            env[s.symbol] = xs[i] * self.nominal[i]
        k = 0
        for p in system.parameters:
            if p.is_design_variable:
                env[p.symbol] = ps[k] * self.pscale[k]
                k += 1
            else:
                env[p.symbol] = float(parameters.get(p.name, p.value))
        nz = len(system.unknowns)
        if form == "best":
            form = "schur" if system.kkt_blocks else "auto"
        if form == "auto":
            form = "mx" if nz > MX_ABOVE_NZ else "sx"
        if form not in ("sx", "mx", "schur"):
            raise ValueError(f"form {form!r}: expected 'sx', 'mx', 'schur', 'auto' or 'best'")
        if form == "schur" and not system.kkt_blocks:
            raise ValueError(f"form 'schur': {system.name} has no KKT matrix with a diagonal "
                             f"mass matrix")
        self.form, self.linsol = form, ((linsol or MX_LINSOL) if form == "mx" else None)
        self.nx, self.np, self.nz = nx, npar, nz
        if form == "mx":
            self.dae, self.dae_augmented = self._build_mx(system, env, xs, ps, t, self.linsol)
        else:
            self.dae, self.dae_augmented = self._build_sx(system, env, xs, ps, t,
                                                          schur=form == "schur")
        self.jit = bool(jit) and form != "mx"
        if self.jit:
            self.dae, self.dae_augmented = _compiled(self.dae), _compiled(self.dae_augmented)
        self.build_s = time.perf_counter() - t_build
        self._functions = {}

    def _build_sx(self, system, env, xs, ps, t, schur=False):
        """Everything in SX: `z = solve(A, b)` formed symbolically (the fastest
        right-hand side for small systems; the expression grows too fast with
        nz), or with `schur` through the Schur complement of the diagonal mass
        matrix (kkt_solve_sx)."""
        nx, npar, nz = self.nx, self.np, self.nz
        cache = {}
        b = ca.vertcat(*[to_casadi(e, env, cache) for e in system.system_rhs])
        if schur:
            z = kkt_solve_sx(system, b, lambda e: to_casadi(e, env, cache))
        else:
            A = ca.SX(nz, nz)
            for i in range(nz):
                for j in range(nz):
                    e = system.system_matrix[i, j]
                    if e != 0:
                        A[i, j] = to_casadi(e, env, cache)
            z = ca.solve(A, b)
        for k, zk in enumerate(system.unknowns):
            env[zk] = z[k]
        g = ca.vertcat(*[to_casadi(sp.sympify(s.derivative), env, cache) / self.nominal[i]
                         for i, s in enumerate(system.states)])
        dae = {"x": xs, "p": ps, "t": t, "ode": g}
        # the forward sensitivity ODE written out with CasADi's AD (the generator's
        # approach, with CasADi's derivatives): d/dt S = g_x S + g_p, S = dxs/dps
        S = ca.SX.sym("S", nx, npar)
        dS = ca.mtimes(ca.jacobian(g, xs), S) + ca.jacobian(g, ps)
        dae_augmented = {"x": ca.vertcat(xs, ca.vec(S)), "p": ps, "t": t,
                         "ode": ca.vertcat(g, ca.vec(dS))}
        return dae, dae_augmented

    def _build_mx(self, system, env, xs, ps, t, linsol):
        """A, b and g as SX Functions (the unknowns z an input of g), the solve a
        numeric linear-solver node in MX: the graph stays as small as the SymPy
        equations, and CasADi differentiates through the solve (dz = A^-1 (db - dA z))
        for cvodes' Jacobian and for the sensitivities."""
        nx, npar, nz = self.nx, self.np, self.nz
        cache = {}
        # only the structural nonzeros: the linear solver factorises that pattern
        rows, cols, vals = [], [], []
        for i in range(nz):
            for j in range(nz):
                e = system.system_matrix[i, j]
                if e != 0:
                    rows.append(i)
                    cols.append(j)
                    vals.append(to_casadi(e, env, cache))
        A = ca.SX.triplet(rows, cols, ca.vertcat(*vals), nz, nz)
        b = ca.vertcat(*[to_casadi(e, env, cache) for e in system.system_rhs])
        zs = ca.SX.sym("z", nz)
        for k, zk in enumerate(system.unknowns):
            env[zk] = zs[k]
        g = ca.vertcat(*[to_casadi(sp.sympify(s.derivative), env, cache) / self.nominal[i]
                         for i, s in enumerate(system.states)])
        self.A_fun = ca.Function("A_fun", [xs, ps, t], [A], ["xs", "ps", "t"], ["A"])
        self.b_fun = ca.Function("b_fun", [xs, ps, t], [b], ["xs", "ps", "t"], ["b"])
        self.g_fun = ca.Function("g_fun", [xs, zs, ps, t], [g], ["xs", "z", "ps", "t"], ["g"])
        xm, pm, tm = ca.MX.sym("xs", nx), ca.MX.sym("ps", npar), ca.MX.sym("t")
        zm = ca.solve(self.A_fun(xm, pm, tm), self.b_fun(xm, pm, tm), linsol)
        gm = self.g_fun(xm, zm, pm, tm)
        dae = {"x": xm, "p": pm, "t": tm, "ode": gm}
        # d/dt S = g_x S + g_p as one forward sweep with np directions [S_k; e_k]
        # (cheaper than the nx x nx Jacobian g_x when np << nx)
        S = ca.MX.sym("S", nx, npar)
        dS = ca.jtimes(gm, ca.vertcat(xm, pm), ca.vertcat(S, ca.DM.eye(npar)))
        dae_augmented = {"x": ca.vertcat(xm, ca.vec(S)), "p": pm, "t": tm,
                         "ode": ca.vertcat(gm, ca.vec(dS))}
        return dae, dae_augmented

    def functions(self, grid, plugin, opts):
        """(states-only function, states-and-sensitivities function) of the scaled p,
        and the time it took to build them.  The sensitivities are CasADi's own
        forward derivatives of the integrator."""
        key = (tuple(grid), plugin, tuple(sorted(opts.items())))
        if key in self._functions:
            return self._functions[key]
        t0 = time.perf_counter()
        grid = [float(v) for v in grid]
        F = ca.integrator("F", plugin, self.dae, grid[0], grid[1:], opts)
        ps = ca.MX.sym("ps", self.np)
        # x0(p) = x0 + S0 (p - p0), scaled
        p = ps * self.pscale
        x0s = (self.x0 + ca.mtimes(ca.DM(self.s0), p - self.p0)) / self.nominal
        xf = F(x0=x0s, p=ps)["xf"]                      # nx x (ngrid - 1)
        states = ca.Function("states", [ps], [xf])
        flat = ca.vec(xf)
        jac = ca.jtimes(flat, ps, ca.DM.eye(self.np))   # forward mode, one direction per p
        both = ca.Function("both", [ps], [xf, jac])
        self._functions[key] = (states, both, time.perf_counter() - t0)
        return self._functions[key]

    def augmented_function(self, grid, plugin, opts):
        """One integrator over states and the AD-built sensitivity ODE."""
        key = ("augmented", tuple(grid), plugin, tuple(sorted(opts.items())))
        if key in self._functions:
            return self._functions[key]
        t0 = time.perf_counter()
        grid = [float(v) for v in grid]
        F = ca.integrator("Fa", plugin, self.dae_augmented, grid[0], grid[1:], opts)
        self._functions[key] = (F, time.perf_counter() - t0)
        return self._functions[key]

    def simulate(self, grid, plugin="cvodes", opts=None, sensitivities=True, augmented=False):
        """States (len(grid) x nx, unscaled, FMU order) and, if asked, their
        sensitivities (len(grid) x nx x np, unscaled).  `augmented`: integrate the
        AD-built sensitivity ODE with the states instead of asking the integrator
        for its forward derivatives."""
        opts = dict(opts or {})
        ps = self.p0 / self.pscale
        x0 = self.x0[None, :]
        if sensitivities and augmented:
            F, _ = self.augmented_function(grid, plugin, opts)
            s0 = self.s0 * self.pscale[None, :] / self.nominal[:, None]
            xa0 = np.concatenate([self.x0 / self.nominal, s0.T.ravel()])
            xf = np.array(F(x0=xa0, p=ps)["xf"])            # nx (1 + np) x (ngrid - 1)
            X = np.vstack([x0, (xf[:self.nx] * self.nominal[:, None]).T])
            Ss = xf[self.nx:].T.reshape(-1, self.np, self.nx).transpose(0, 2, 1)
            S = Ss * self.nominal[None, :, None] / self.pscale[None, None, :]
            return X, np.concatenate([self.s0[None], S], axis=0)
        states, both, _ = self.functions(grid, plugin, opts)
        if not sensitivities:
            xf = np.array(states(ps))
            return np.vstack([x0, (xf * self.nominal[:, None]).T]), None
        xf, jac = both(ps)
        xf, jac = np.array(xf), np.array(jac)
        X = np.vstack([x0, (xf * self.nominal[:, None]).T])
        ng = len(grid) - 1
        # vec() is column-major: entry (i, k) of xf is row k * nx + i
        J = jac.reshape(ng, self.nx, self.np)
        S = J * self.nominal[None, :, None] / self.pscale[None, None, :]
        S = np.concatenate([self.s0[None], S], axis=0)
        return X, S


# the generated C goes to the temporary folder: a run killed half-way leaves
# its jit_tmp*.c there, not in the working folder
JIT_OPTIONS = {"jit": True, "compiler": "shell",
               "jit_options": {"flags": ["-O2"], "directory": tempfile.gettempdir() + os.sep}}


def _compiled(dae):
    """An SX ODE as a call of a Function that CasADi compiles to C (and its
    derivatives, built when the integrator first asks for them); 3x (chain
    N = 4) to 6x (N = 8) faster cvodes runs with sensitivities than CasADi's
    SX virtual machine, the same numbers bit for bit, after a one-time
    compilation of ~10 s (N = 4) to ~60 s (N = 8)."""
    f = ca.Function("ode", [dae["x"], dae["p"], dae["t"]], [dae["ode"]], ["x", "p", "t"],
                    ["ode"], JIT_OPTIONS)
    x = ca.MX.sym("x", dae["x"].shape[0])
    p = ca.MX.sym("p", dae["p"].shape[0])
    t = ca.MX.sym("t")
    return {"x": x, "p": p, "t": t, "ode": f(x, p, t)}


def jit_available():
    """Whether CasADi can compile with the system C compiler."""
    import shutil
    return ca is not None and shutil.which("cc") is not None


def kkt_solve_sx(system, b, convert):
    """[M Phi^T; Phi 0] [a; mu] = [b1; b2] in SX, as the generated C does
    (generator/schur_c.py): S = Phi M^-1 Phi^T on its structural nonzeros,
    S = L diag(d) L^T in the fill-reducing order of the constraints, then
    S mu = Phi M^-1 b1 - b2 and a = M^-1 (b1 - Phi^T mu).  (Without the
    C's scaling to a unit diagonal, which only serves its condition check.)
    `convert`: SymPy -> SX."""
    from codesign.generator.elimination import minimum_degree_plan
    n, m = system.kkt_blocks
    A = system.system_matrix
    minv = [1.0 / convert(A[k, k]) for k in range(n)]
    rows = [[k for k in range(n) if A[n + i, k] != 0] for i in range(m)]
    phi = {(i, k): convert(A[n + i, k]) for i in range(m) for k in rows[i]}
    coupled = [(i, j) for i in range(m) for j in range(i) if set(rows[i]) & set(rows[j])]
    plan = minimum_degree_plan(m, coupled)
    order, pairs = plan.order, set(coupled)
    # S in elimination positions: the lower triangle of its pattern and the fill
    S = {}
    for a_ in range(m):
        for c in [a_] + [c for c in range(a_) if (order[a_], order[c]) in pairs
                         or (order[c], order[a_]) in pairs]:
            i, j = order[a_], order[c]
            S[a_, c] = sum((phi[i, k] * phi[j, k] * minv[k] for k in rows[i] if k in rows[j]),
                           ca.SX(0))
    for k, col in enumerate(plan.columns):
        for i in col:
            S.setdefault((i, k), ca.SX(0))
            for j in col:
                if j <= i:
                    S.setdefault((i, j), ca.SX(0))
    # right-looking L diag(d) L^T on the pattern
    for k, col in enumerate(plan.columns):
        u = {i: S[i, k] for i in col}
        for i in col:
            S[i, k] = u[i] / S[k, k]
        for p_, i in enumerate(col):
            for j in col[:p_ + 1]:
                S[i, j] = S[i, j] - S[i, k] * u[j]
    b1, b2 = [b[k] for k in range(n)], [b[n + i] for i in range(m)]
    y = [sum((phi[order[k], c] * minv[c] * b1[c] for c in rows[order[k]]), ca.SX(0))
         - b2[order[k]] for k in range(m)]
    for k, col in enumerate(plan.columns):      # L y' = y, diag, L^T mu = y''
        for i in col:
            y[i] = y[i] - S[i, k] * y[k]
    y = [y[k] / S[k, k] for k in range(m)]
    for k in reversed(range(m)):
        for i in plan.columns[k]:
            y[k] = y[k] - S[i, k] * y[i]
    mu = [None] * m
    for k in range(m):
        mu[order[k]] = y[k]
    acc = [b1[c] - sum((phi[i, c] * mu[i] for i in range(m) if (i, c) in phi), ca.SX(0))
           for c in range(n)]
    return ca.vertcat(*[minv[c] * acc[c] for c in range(n)], *mu)


# CVODES' two families: BDF with Newton iterations (its default; for stiff
# problems) and Adams with fixed-point iterations (no Jacobian: the nonstiff
# choice)
CVODES_METHODS = {
    "bdf": {"linear_multistep_method": "bdf", "nonlinear_solver_iteration": "newton"},
    "adams": {"linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"},
}


def modes(quick=False, n_intervals=100):
    """CasADi integrator settings to sweep: (label, plugin, [(knob, opts)]); the knob
    is the tolerance, or for the fixed-step RK4 the total number of steps."""
    # down to 1e-12 in the full sweep: CVODES' error at rtol 1e-10 is still above 1e-8 on
    # the loader and the chains, and the 1e-8 column of the ratios needs a CasADi point
    tols = [1e-4, 1e-6, 1e-8] if quick else [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10,
                                              1e-11, 1e-12]
    out = [(f"casadi cvodes {method}", "cvodes",
            [(tol, {"reltol": tol, "abstol": tol, "max_num_steps": 200000,
                    **CVODES_METHODS[method]}) for tol in tols])
           for method in ("bdf", "adams")]
    if not quick:
        out.append(("casadi idas", "idas",
                    [(tol, {"reltol": tol, "abstol": tol, "max_num_steps": 200000})
                     for tol in tols[::2]]))
    per_interval = [1, 4] if quick else [1, 2, 4, 8, 16]
    out.append(("casadi rk4", "rk", [(k * n_intervals, {"number_of_finite_elements": k * n_intervals})
                                     for k in per_interval]))
    return out
