"""The multibody constrained formulation: cross-checked against the
Lagrangian form (the thesis's own check), finite differences of the FMU,
energy conservation, constraint drift, and bad joint sets."""
import numpy as np
import pytest
import sympy as sp
from fmpy.validation import validate_fmu

from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator import ModelDefinitionError, MultibodyModel, generate_fmu
from codesign.optimizer import FMURunner, SimulationError
from codesign.optimizer.scipy_driver import ScipyFMUIntegrator

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
TIGHT = 1e-12


def _rel_err(a, b):
    scale = max(np.max(np.abs(a)), np.max(np.abs(b)))
    return np.max(np.abs(a - b)) / scale if scale > 0 else 0.0


@pytest.mark.parametrize("controller", ["pd", "generic"])
def test_multibody_and_lagrange_forms_agree(build_fmu, controller):
    signals = ["theta", "dtheta", "v1", "J"]
    results = {}
    for form in ["lagrange", "multibody"]:
        with FMURunner(build_fmu(DOUBLE_SLIDER, f"{form}-{controller}", "all").path) as r:
            names = signals + [f"d({s})/d({p})" for p in r.design_variables for s in signals]
            results[form] = r.simulate(outputs=names, relative_tolerance=TIGHT,
                                       output_interval=0.01)
            design = list(r.design_variables)
    assert len(design) == (5 if controller == "pd" else 8)
    for name in results["lagrange"].dtype.names[1:]:
        err = _rel_err(results["lagrange"][name], results["multibody"][name])
        assert err < 1e-7, f"{name}: {err:.2e}"


def _fd_check(runner, signals, tolerance=1e-6, at_start_only=()):
    """Richardson central differences of the FMU vs its sensitivity outputs.

    A sensitivity that is zero in exact arithmetic (energy of a conservative
    mechanism vs a length that does not move its initial height) cannot be
    checked relative to its own size: it must then be below 1e-7 of the
    signal's natural scale max|v| / nominal(p)."""
    exact_names = [f"d({s})/d({p})" for p in runner.design_variables for s in signals]
    exact = runner.simulate(outputs=signals + exact_names, relative_tolerance=TIGHT,
                            output_interval=0.02)
    worst = 0.0
    for p, var in runner.design_variables.items():
        p0, h = float(var.start), 1e-3 * float(var.nominal)

        def diff(step):
            a = runner.simulate({p: p0 + step}, outputs=signals, relative_tolerance=TIGHT,
                                output_interval=0.02)
            b = runner.simulate({p: p0 - step}, outputs=signals, relative_tolerance=TIGHT,
                                output_interval=0.02)
            return {s: (a[s] - b[s]) / (2 * step) for s in signals}
        d1, d2 = diff(h), diff(h / 2)
        for s in signals:
            fd = (4 * d2[s] - d1[s]) / 3
            e = exact[f"d({s})/d({p})"]
            natural = np.max(np.abs(exact[s])) / float(var.nominal)
            if max(np.max(np.abs(e)), np.max(np.abs(fd))) < 1e-7 * natural:
                continue   # zero sensitivity, both agree it is zero to 1e-7
            err = _rel_err(e, fd)
            worst = max(worst, err)
            assert err < tolerance, f"d({s})/d({p}): {err:.2e}"
            if s in at_start_only:
                assert abs(e[0] - fd[0]) <= tolerance * max(abs(fd[0]), 1e-300) + 1e-12
    return exact


def test_multibody_sensitivities_match_finite_differences(build_fmu):
    with FMURunner(build_fmu(DOUBLE_SLIDER, "multibody-pd", "all").path) as r:
        exact = _fd_check(r, ["theta", "x1", "y2", "xb", "yb", "dx1", "J"])
        # L moves the sliders at t = 0: x1 = L sin(theta0), y2 = L cos(theta0)
        assert exact["d(x1)/d(L)"][0] == pytest.approx(np.sin(np.pi / 6), rel=1e-12)
        assert exact["d(y2)/d(L)"][0] == pytest.approx(np.cos(np.pi / 6), rel=1e-12)
        assert exact["d(xb)/d(L)"][0] == pytest.approx(np.sin(np.pi / 6) / 2, rel=1e-12)


@pytest.mark.parametrize("variant", ["conservative", "pd"])
def test_slider_crank_validates_and_matches_finite_differences(build_fmu, variant):
    built = build_fmu(SLIDER_CRANK, variant, "all")
    assert validate_fmu(str(built.path)) == []
    with FMURunner(built.path) as r:
        signals = ["phi_crank", "x_slider", "dphi_rod", "energy"]
        if variant == "pd":
            signals += ["J", "u"]
        exact = _fd_check(r, signals)
        # the initial pose follows r and l: x_slider(0) = r cos(th0) + l cos(beta0) with
        # sin(beta0) = -r sin(th0) / l, so d x_slider(0) / d l = 1 / cos(beta0) (by hand)
        th0 = np.pi / 3
        beta0 = np.arcsin(-0.2 * np.sin(th0) / 0.6)
        assert exact["d(x_slider)/d(l)"][0] == pytest.approx(1 / np.cos(beta0), rel=1e-10)


def test_slider_crank_conserves_energy(build_fmu):
    """Energy is conserved by the equations (checked with a tight independent
    integrator, scipy DOP853 driving the FMU) and by fmpy's CVode to within an
    error that falls with the tolerance."""
    path = build_fmu(SLIDER_CRANK, "conservative", "none").path
    t = np.linspace(0.0, 10.0, 501)
    with ScipyFMUIntegrator(path) as s:
        X = s.simulate(t, method="DOP853", rtol=1e-13)
        e = np.array([s.outputs_at(ti, xi, ["energy"])[0] for ti, xi in zip(t, X)])
    assert np.ptp(X[:, s.state_names.index("phi_crank")]) > 0.5     # it really moves
    assert np.max(np.abs(e - e[0])) / abs(e[0]) < 1e-10
    drift = []
    with FMURunner(path) as r:
        for tol in [1e-8, 1e-10, 1e-12]:
            res = r.simulate(outputs=["energy"], relative_tolerance=tol, stop_time=10.0,
                             output_interval=0.02)
            drift.append(np.max(np.abs(res["energy"] - e[0])) / abs(e[0]))
    assert drift[0] > drift[1] > drift[2] and drift[2] < 1e-7, drift


def test_constraint_drift_over_100_s(build_fmu, record_property):
    """With Baumgarte stabilisation the drift stays below 1e-6 over 100 s; without it
    it is recorded (not hidden): it grows, as the thesis's 2.7.1.2 warns."""
    drift = {}
    with FMURunner(build_fmu(SLIDER_CRANK, "conservative", "none").path) as r:
        for label, ab in [("baumgarte", {}), ("none", {"alpha": 0.0, "beta": 0.0})]:
            res = r.simulate(ab, outputs=["constraint_norm", "constraint_velocity_norm"],
                             relative_tolerance=1e-8, stop_time=100.0, output_interval=0.1)
            drift[label] = float(np.max(res["constraint_norm"]))
    record_property("drift_with_baumgarte", drift["baumgarte"])
    record_property("drift_without_stabilisation", drift["none"])
    print(f"max constraint_norm over 100 s at rtol 1e-8: {drift}")
    assert drift["baumgarte"] < 1e-6
    assert drift["none"] > drift["baumgarte"]


# ---- bad input ----------------------------------------------------------

def _two_links():
    m = MultibodyModel("bad", stop_time=1.0)
    a = m.body("a", mass=1, inertia=0.1, x0=0.5, y0=0)
    return m, a


def test_joint_on_unknown_body():
    m, a = _two_links()
    with pytest.raises(ModelDefinitionError, match="body 'nobody' is not defined.*bodies: ground, a"):
        m.revolute("nobody", (0, 0), a, (-0.5, 0))


def test_point_with_wrong_dimension():
    m, a = _two_links()
    with pytest.raises(ModelDefinitionError, match="point on a: expected a 2-vector.*3x1"):
        m.revolute(m.ground, (0, 0), a, (-0.5, 0, 0))


def test_redundant_row_is_a_generation_error(tmp_path):
    m, a = _two_links()
    m.revolute(m.ground, (0, 0), a, (-0.5, 0), name="pin")
    m.fix_coordinate(a, "phi", name="clamp")
    m.angle_driver(a, 0, name="again")           # repeats the clamp
    with pytest.raises(ModelDefinitionError, match="joint 'again'.*redundant"):
        generate_fmu(m, output_dir=tmp_path)


def test_rank_deficient_joint_set_is_a_generation_error(tmp_path):
    m = MultibodyModel("rankdef", stop_time=1.0)
    a = m.body("a", mass=1, inertia=0.1, x0=0.5, y0=0)
    m.revolute(m.ground, (0, 0), a, (-0.5, 0), name="pin")
    m.angle_driver(a, 0, name="drive")
    m.angle_driver(a, 0, name="drive_twice")
    with pytest.raises(ModelDefinitionError, match="redundant.*drive_twice.*rank deficient"):
        generate_fmu(m, sensitivities="none", output_dir=tmp_path)


@pytest.mark.parametrize("hold", ["fix_coordinate", "coordinate_driver"])
def test_parameter_that_makes_the_joints_singular_is_an_fmi_error(tmp_path, hold):
    """Pin at the origin plus y held: fine unless the rod points straight up
    (cos phi0 = 0), where the rows are dependent.  Checked in the FMU at
    initialisation, naming the row and its joint; y held by an eliminated
    coordinate (fix_coordinate) and by a constraint row (coordinate_driver)."""
    m = MultibodyModel(f"singular_at_init_{hold}", stop_time=0.5)
    phi0 = m.parameter("phi0", 0.3, unit="rad")
    b = m.body("b", mass=1, inertia=0.1, x0=0.5 * sp.cos(phi0), y0=0.5 * sp.sin(phi0), phi0=phi0)
    m.revolute(m.ground, (0, 0), b, (-0.5, 0), name="pin")
    if hold == "fix_coordinate":
        m.fix_coordinate(b, "y", name="hold_y")           # eliminated: y_b constant
    else:
        m.coordinate_driver(b, "y", 0.5 * sp.sin(phi0), name="hold_y")
    m.gravity(9.81)
    built = generate_fmu(m, sensitivities="none", output_dir=tmp_path)
    with FMURunner(built.path) as r:
        res = r.simulate(outputs=["phi_b"])
        assert res["phi_b"][-1] == pytest.approx(0.3, abs=1e-9)     # held: no motion
        with pytest.raises(SimulationError) as info:
            r.simulate({"phi0": float(np.pi / 2)}, outputs=["phi_b"])
    text = str(info.value)
    assert "rank deficient" in text or "singular" in text
    assert "joint 'hold_y'" in text or "joint 'pin'" in text


def test_initial_pose_that_cannot_be_assembled(tmp_path):
    """A triangle of two unit links between ground pins a distance d apart:
    it assembles for d = 1 and cannot for d = 3 > 2 (Newton fails; the FMU says
    which row and joint)."""
    m = MultibodyModel("triangle", stop_time=0.5)
    d = m.parameter("d", 1.0, unit="m", positive=True)
    c60, s60 = 0.5, np.sqrt(3) / 2
    a = m.body("a", mass=1, inertia=0.1, x0=c60 / 2, y0=s60 / 2, phi0=np.pi / 3)
    b = m.body("b", mass=1, inertia=0.1, x0=1 - c60 / 2, y0=s60 / 2, phi0=2 * np.pi / 3)
    m.revolute(m.ground, (0, 0), a, (-0.5, 0), name="left")
    m.revolute(m.ground, (d, 0), b, (-0.5, 0), name="right")
    m.revolute(a, (0.5, 0), b, (0.5, 0), name="apex")
    m.gravity(9.81)
    built = generate_fmu(m, sensitivities="none", output_dir=tmp_path)
    with FMURunner(built.path) as r:
        res = r.simulate({"d": 1.2}, outputs=["phi_a", "constraint_norm"])
        assert res["constraint_norm"][0] < 1e-12          # re-assembled for d = 1.2
        with pytest.raises(SimulationError) as info:
            r.simulate({"d": 3.0}, outputs=["phi_a"])
    text = str(info.value)
    assert "initial assembly failed" in text and "joint '" in text


def test_spring_damper_between_points_conserves_energy_with_its_potential(tmp_path):
    """A rod pinned at one end, a linear spring from its tip to a ground point:
    T + V_gravity + k/2 (l - l0)^2 is conserved (c = 0); with c > 0 it only falls."""
    m = MultibodyModel("spring_pendulum", stop_time=3.0)
    k = m.parameter("k", 40.0, unit="N/m")
    c = m.parameter("c", 0.0, unit="N.s/m", nonnegative=True)
    rod = m.body("rod", mass=2.0, inertia=2.0 / 12, x0=0.5, y0=0.0, phi0=0.0)
    m.revolute(m.ground, (0, 0), rod, (-0.5, 0), name="pivot")
    anchor = (1.0, 1.0)
    m.spring_damper(rod, (0.5, 0), m.ground, anchor, k=k, c=c, length0=0.6)
    m.gravity(9.81)
    tip = m.position(rod, (0.5, 0))
    length = sp.sqrt((tip[0] - anchor[0])**2 + (tip[1] - anchor[1])**2)
    m.output("energy", m.kinetic_energy() + m.potential_energy() + k / 2 * (length - 0.6)**2)
    built = generate_fmu(m, sensitivities="none", output_dir=tmp_path)
    t = np.linspace(0, 3, 151)
    with ScipyFMUIntegrator(built.path) as s:
        X = s.simulate(t, method="DOP853", rtol=1e-13)
        e = np.array([s.outputs_at(ti, xi, ["energy"])[0] for ti, xi in zip(t, X)])
        assert np.ptp(X[:, s.state_names.index("phi_rod")]) > 0.3
        assert np.max(np.abs(e - e[0])) < 1e-9 * np.max(np.abs(e))
        X = s.simulate(t, parameters={"c": 2.0}, method="DOP853", rtol=1e-12)
        e = np.array([s.outputs_at(ti, xi, ["energy"])[0] for ti, xi in zip(t, X)])
    assert np.all(np.diff(e) < 1e-9) and e[-1] < e[0] - 1e-3
