"""The four-bar crank-rocker of docs/models/four_bar.md against an independent
derivation: one degree of freedom, the crank angle, with the coupler and the
rocker placed by intersecting two circles (not the model file's law of
cosines), Lagrange's equation in the crank angle, integrated by scipy."""
import numpy as np
import pytest
import sympy as sp
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from conftest import ROOT
from codesign.generator.loading import load_model
from codesign.optimizer import FMURunner
from codesign.optimizer.check import check_sensitivities, passes

FOUR_BAR = ROOT / "fmus" / "four_bar.py"
# a design away from the nominal one (and a crank that does not start on the x axis),
# so that every parameter's way into the equations and the initial pose is exercised
DESIGN = dict(L_coupler=0.38, Kp=35.0, Kd=0.8, k=120.0, c=2.5, theta0=0.3)
SIGNALS = ["theta_crank", "theta_rocker", "theta_ref", "J", "u", "x_tip", "y_tip",
           "spring_force", "energy"]


@pytest.fixture(scope="module")
def fmus(build_fmu):
    return {v: build_fmu(FOUR_BAR, v, "all").path for v in ("pd", "pd-minimal")}


def _parameters(runner):
    values = {n: float(v.start) for n, v in runner.parameters.items()
              if v.type == "Real" and not n.startswith("cs_")}
    return {**values, **DESIGN}


def _reference(P, times):
    """theta, omega, J and the outputs from the one-degree-of-freedom model."""
    th = sp.Symbol("th")
    a, b, c, d = P["L_crank"], P["L_coupler"], P["L_rocker"], P["L_ground"]
    A = sp.Matrix([a * sp.cos(th), a * sp.sin(th)])
    O4 = sp.Matrix([d, 0])
    # B: the intersection of the circles |B - A| = b and |B - O4| = c left of A -> O4
    dist = sp.sqrt(((O4 - A).T * (O4 - A))[0])
    u = (O4 - A) / dist
    along = (b**2 - c**2 + dist**2) / (2 * dist)
    B = A + along * u + sp.sqrt(b**2 - along**2) * sp.Matrix([-u[1], u[0]])
    phi3 = sp.atan2(B[1] - A[1], B[0] - A[0])
    phi4 = sp.atan2(B[1], B[0] - d)
    bars = [(a, A / 2, th), (b, (A + B) / 2, phi3), (c, (O4 + B) / 2, phi4)]
    # T = 1/2 M(th) dth^2: each bar's translation of its centre and rotation about it
    M = sum(P["rho"] * L * ((sp.diff(G, th).T * sp.diff(G, th))[0]
                            + L**2 / 12 * sp.diff(phi, th)**2) for L, G, phi in bars)
    V = sum(P["rho"] * L * P["g"] * G[1] for L, G, _ in bars)
    anchor = sp.Matrix([P["x_anchor"], P["y_anchor"]])
    ell = sp.sqrt(((B - anchor).T * (B - anchor))[0])
    exprs = dict(M=M, dM=sp.diff(M, th), dV=sp.diff(V, th), ell=ell, dell=sp.diff(ell, th),
                 phi4=phi4, Bx=B[0], By=B[1], V=V)
    # one function, its common subexpressions shared: fast enough for rtol 1e-12
    evaluate = sp.lambdify(th, list(exprs.values()), "math", cse=True)
    f = {name: np.vectorize(lambda x, k=k: evaluate(x)[k]) for k, name in enumerate(exprs)}

    def kinematics(x):
        return dict(zip(exprs, evaluate(float(x))))

    ell0 = f["ell"](P["theta0"])
    T = P["t_move"]

    def reference(t):
        s = min(max(t / T, 0.0), 1.0)
        ref = P["theta0"] + 2 * np.pi * (10 * s**3 - 15 * s**4 + 6 * s**5)
        dref = 2 * np.pi * (30 * s**2 - 60 * s**3 + 30 * s**4) / T if 0 < t < T else 0.0
        return ref, dref

    def torque(t, x, w):
        ref, dref = reference(t)
        return -(P["Kp"] * (x - ref) + P["Kd"] * (w - dref))

    def tension(x, w):
        return P["k"] * (f["ell"](x) - ell0) + P["c"] * f["dell"](x) * w

    def rhs(t, y):
        x, w, _ = y
        k = kinematics(x)
        force = P["k"] * (k["ell"] - ell0) + P["c"] * k["dell"] * w     # the tension
        Q = torque(t, x, w) - k["dV"] - force * k["dell"]
        return [w, (Q - 0.5 * k["dM"] * w**2) / k["M"], (x - reference(t)[0])**2]

    # integrated in two pieces: the reference's jerk jumps at t_move
    y0, pieces = [P["theta0"], 0.0, 0.0], []
    for t_a, t_b in ((0.0, T), (T, times[-1])):
        seg = times[(times >= t_a) & (times <= t_b)]
        sol = solve_ivp(rhs, (t_a, t_b), y0, method="DOP853", rtol=1e-12, atol=1e-13,
                        t_eval=seg, dense_output=True)
        pieces.append((seg, sol.y))
        y0 = sol.sol(t_b)
    t_all = np.concatenate([pieces[0][0], pieces[1][0][pieces[1][0] > T]])
    y_all = np.hstack([pieces[0][1], pieces[1][1][:, pieces[1][0] > T]])
    assert np.array_equal(t_all, times)
    x, w, J = y_all
    refs = np.array([reference(t)[0] for t in times])
    ell_x = f["ell"](x)
    return dict(theta_crank=x, theta_rocker=f["phi4"](x), theta_ref=refs, J=J,
                u=np.array([torque(t, xi, wi) for t, xi, wi in zip(times, x, w)]),
                x_tip=f["Bx"](x), y_tip=f["By"](x), spring_force=tension(x, w),
                energy=0.5 * f["M"](x) * w**2 + f["V"](x) + 0.5 * P["k"] * (ell_x - ell0)**2)


def test_the_fmu_validates_and_follows_the_one_degree_of_freedom_reference(fmus):
    """Crank and rocker angles and J to 1e-9 of their size over the whole run, at a
    design away from the nominal one; the outputs a designer reads as well."""
    assert validate_fmu(str(fmus["pd"])) == []
    with FMURunner(fmus["pd"], path="auto") as r:
        res = r.simulate(DESIGN, SIGNALS + ["constraint_norm"], relative_tolerance=1e-11,
                         output_interval=0.01)
        P = _parameters(r)
    ref = _reference(P, res["time"])
    assert res["theta_crank"][-1] == pytest.approx(P["theta0"] + 2 * np.pi, abs=0.05)
    assert np.ptp(res["theta_rocker"]) > 0.5          # the rocker swings, ~40 degrees
    for name in SIGNALS:
        size = np.max(np.abs(ref[name]))
        err = np.max(np.abs(res[name] - ref[name])) / size
        assert err < 1e-9, f"{name}: {err:.2e} of its size {size:.3g}"
    assert np.max(res["constraint_norm"]) < 1e-10


def test_the_declared_initial_pose_closes_the_loop():
    """The model's initial pose (its closed-form loop closure) satisfies every joint at
    the nominal and at another design, so the spring's free length is its length at
    the assembled pose: no force at t = 0."""
    model = load_model(FOUR_BAR, "pd")
    for design in ({}, DESIGN):
        values = {p.symbol: design.get(n, p.value) for n, p in model.parameters.items()}
        pose = {}
        for body in model.bodies.values():
            if not body.is_ground:
                pose.update({q: float(e.xreplace(values)) for q, e in zip(body.symbols,
                                                                             body.initial)})
        residuals = [float(row.expr.xreplace(values).xreplace(pose)) for row in model.rows]
        assert len(residuals) == 8 and max(map(abs, residuals)) < 1e-15, residuals


def test_the_spring_is_free_at_the_start(fmus):
    with FMURunner(fmus["pd"], path="auto") as r:
        res = r.simulate(DESIGN, ["spring_force", "u"], relative_tolerance=1e-10)
    assert abs(res["spring_force"][0]) < 1e-12 and abs(res["u"][0]) < 1e-12


def test_the_minimal_and_maximal_forms_agree(fmus):
    names = ["theta_crank", "theta_rocker", "J", "u", "d(J)/d(L_coupler)", "d(J)/d(Kp)",
             "d(theta_rocker)/d(L_coupler)", "d(theta_rocker)/d(k)"]
    runs = {}
    for variant, path in fmus.items():
        with FMURunner(path, path="auto") as r:
            runs[variant] = r.simulate(DESIGN, names, relative_tolerance=1e-11)
    for name in names:
        a, b = runs["pd"][name], runs["pd-minimal"][name]
        assert np.max(np.abs(a - b)) < 1e-8 * np.max(np.abs(a)), name


def test_the_minimal_forms_sensitivities_pass_the_check(fmus):
    """codesign check's defaults on the minimal form (the CLI's run on the maximal form
    is in tests/optimizer/test_check.py): the reference move's end is skipped."""
    with FMURunner(fmus["pd-minimal"], path="auto") as r:
        reports = check_sensitivities(r, DESIGN)
    assert {c.parameter for c in reports} == {"L_coupler", "Kp", "Kd", "k", "c"}
    assert passes(reports, 1e-5), [(c.parameter, c.worst, c.signal) for c in reports]
    assert all(c.skipped == 3 and c.skipped_times == (1.0,) for c in reports)
