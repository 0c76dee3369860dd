"""Initial velocities of multibody bodies (MultibodyModel.body(initial_velocity=...)):
a mechanism started moving matches a Lagrangian model of the same mechanism
started with the same rate (states and sensitivities, their initial values
included), in the maximal and the minimal form; the initial values also match
closed-form kinematics; a given dependent velocity that the joints do not allow
is an error naming the body and the coordinate."""
import numpy as np
import pytest
import sympy as sp

from conftest import ROOT
from codesign.generator import LagrangianModel, ModelDefinitionError, MultibodyModel, generate_fmu
from codesign.generator.closed_loop import build_system
from codesign.optimizer import FMURunner, SimulationError

SLIDER_CRANK = ROOT / "fmus" / "slider_crank.py"
PI = sp.pi.evalf(17)
TIGHT = 1e-12


def _rel_err(a, b):
    scale = max(np.max(np.abs(a)), np.max(np.abs(b)))
    return np.max(np.abs(a - b)) / scale if scale > 0 else 0.0


def _compare(reference, other, names, tolerance=1e-7):
    for name in names:
        err = _rel_err(reference[name], other[name])
        assert err < tolerance, f"{name}: {err:.2e}"
        assert other[name][0] == pytest.approx(reference[name][0], rel=1e-9, abs=1e-12), name


# ---- slider-crank: the shipped model (crank rate omega0) against Lagrange ----

def _slider_crank_lagrange():
    """The shipped slider-crank in one coordinate, the crank angle: every
    position follows from it by the geometry of docs/models/slider_crank.md."""
    m = LagrangianModel("slider_crank_lagrange", stop_time=2.0, tolerance=1e-8)
    mc = m.parameter("m_crank", 1.0, positive=True)
    mr = m.parameter("m_rod", 2.0, positive=True)
    ms = m.parameter("m_slider", 3.0, positive=True)
    g = m.parameter("g", 9.81)
    th0 = m.parameter("theta0", PI / 3)
    om0 = m.parameter("omega0", 0.0)
    r = m.design_variable("r", 0.2, (0.05, 0.5), positive=True)
    l = m.design_variable("l", 0.6, (0.3, 1.5), positive=True)
    th, dth = m.coordinate("phi_crank", velocity="dphi_crank", initial=th0,
                           initial_velocity=om0)
    beta = sp.asin(-r * sp.sin(th) / l)
    xc, yc = r / 2 * sp.cos(th), r / 2 * sp.sin(th)
    xr, yr = r * sp.cos(th) + l / 2 * sp.cos(beta), r * sp.sin(th) + l / 2 * sp.sin(beta)
    xs = r * sp.cos(th) + l * sp.cos(beta)
    v = m.velocity_of
    T = (mc * (v(xc)**2 + v(yc)**2) + mc * r**2 / 12 * dth**2
         + mr * (v(xr)**2 + v(yr)**2) + mr * l**2 / 12 * v(beta)**2 + ms * v(xs)**2) / 2
    V = g * (mc * yc + mr * yr)
    m.set_kinetic_energy(T)
    m.set_potential_energy(V)
    m.output("x_slider", xs)
    m.output("dx_slider", v(xs))
    m.output("phi_rod", beta)
    m.output("dphi_rod", v(beta))
    m.output("energy", T + V)
    return m


SC_SIGNALS = ["phi_crank", "dphi_crank", "x_slider", "dx_slider", "phi_rod", "dphi_rod",
              "energy"]
SC_NAMES = SC_SIGNALS + [f"d({s})/d({p})" for p in ("r", "l") for s in SC_SIGNALS]
OMEGA0 = 3.0


@pytest.fixture(scope="module")
def slider_crank_reference(tmp_path_factory):
    path = generate_fmu(_slider_crank_lagrange(),
                        output_dir=tmp_path_factory.mktemp("sc_lagrange")).path
    with FMURunner(path) as r:
        return r.simulate({"omega0": OMEGA0}, outputs=SC_NAMES, relative_tolerance=TIGHT,
                          output_interval=0.01, stop_time=1.0)


def _slider_crank_start(r, l, theta, omega):
    """Closed-form velocities at the start: beta = asin(-r sin(theta) / l)."""
    beta = np.arcsin(-r * np.sin(theta) / l)
    dbeta = -r * np.cos(theta) * omega / (l * np.cos(beta))
    return {"dphi_rod": dbeta, "dx_slider": -r * np.sin(theta) * omega - l * np.sin(beta) * dbeta}


@pytest.mark.parametrize("variant", ["conservative", "conservative-minimal"])
def test_slider_crank_started_with_a_crank_rate(build_fmu, slider_crank_reference, variant):
    with FMURunner(build_fmu(SLIDER_CRANK, variant, "all").path) as r:
        res = r.simulate({"omega0": OMEGA0}, outputs=SC_NAMES, relative_tolerance=TIGHT,
                         output_interval=0.01, stop_time=1.0)
    ref = slider_crank_reference
    assert res["dphi_crank"][0] == OMEGA0          # the given rate is kept exactly
    # the start by hand, and its sensitivities by central differences of it
    start = _slider_crank_start(0.2, 0.6, np.pi / 3, OMEGA0)
    for name, value in start.items():
        assert res[name][0] == pytest.approx(value, rel=1e-12)
    h = 1e-6
    for k, p in enumerate(("r", "l")):
        lo, hi = [0.2, 0.6], [0.2, 0.6]
        lo[k] -= h
        hi[k] += h
        for name in start:
            fd = (_slider_crank_start(*hi, np.pi / 3, OMEGA0)[name]
                  - _slider_crank_start(*lo, np.pi / 3, OMEGA0)[name]) / (2 * h)
            assert res[f"d({name})/d({p})"][0] == pytest.approx(fd, rel=1e-7), (name, p)
    assert np.ptp(res["phi_crank"]) > 1.0            # it really turns
    _compare(ref, res, SC_NAMES)


# ---- double slider, both forms written here: the rod rate a design variable ----

def _double_slider(form, v1=None, slider1_omega=None, rod_rate=True, name=None):
    """The double slider of docs/models/double_slider.md without its controller,
    started with the rod rate w0 (a design variable).  Multibody: with `rod_rate`
    the rod's rate is given and its angle declared independent, and `v1` (a
    number) gives slider 1's initial velocity, a dependent one; without, only
    slider 1's velocity is given, as the joints' L cos(theta0) w0, and the
    assembly keeps it independent (full pivoting would choose the rod's angle).
    `form`: lagrange, maximal or minimal."""
    lagrange = form == "lagrange"
    options = {} if lagrange else {"form": form}
    m = (LagrangianModel if lagrange else MultibodyModel)(name or f"ds_{form}", stop_time=1.0,
                                                          tolerance=1e-8, **options)
    m1 = m.parameter("m1", 1.0, positive=True)
    m2 = m.parameter("m2", 1.0, positive=True)
    mb = m.parameter("mb", 0.5, positive=True)
    g = m.parameter("g", 9.81)
    th0 = m.parameter("theta0", PI / 6)
    k = m.parameter("k", 100.0)
    L = m.design_variable("L", 1.0, (0.25, 2.5), positive=True)
    w0 = m.design_variable("w0", 2.0, (-10.0, 10.0))
    if lagrange:
        th, dth = m.coordinate("theta", velocity="dtheta", initial=th0, initial_velocity=w0)
        x1, y2 = L * sp.sin(th), L * sp.cos(th)
        xb, yb = x1 / 2, y2 / 2
        v = m.velocity_of
        T = (m1 * v(x1)**2 + m2 * v(y2)**2 + mb * (v(xb)**2 + v(yb)**2)
             + mb * L**2 / 12 * dth**2) / 2
        m.set_kinetic_energy(T)
        m.set_potential_energy(g * (m2 * y2 + mb * yb))
        m.add_force(-k * (x1 - L * sp.sin(th0)), x1)
        out = dict(x1=x1, dx1=v(x1), y2=y2, dy2=v(y2), xb=xb, dxb=v(xb))
    else:
        if not rod_rate:
            v1 = L * sp.cos(th0) * w0
        elif v1 is not None:
            v1 = m.parameter("v1", v1)
        s1 = m.body("slider1", mass=m1, inertia=0, x0=L * sp.sin(th0), y0=0,
                    coordinates=("x1", "y1", "phi1"),
                    initial_velocity=(v1, None, slider1_omega))
        s2 = m.body("slider2", mass=m2, inertia=0, x0=0, y0=L * sp.cos(th0),
                    coordinates=("x2", "y2", "phi2"))
        rod = m.body("rod", mass=mb, inertia=mb * L**2 / 12, x0=L / 2 * sp.sin(th0),
                     y0=L / 2 * sp.cos(th0), phi0=th0 - PI / 2, coordinates=("xb", "yb", "phib"),
                     initial_velocity=(None, None, w0 if rod_rate else None))
        for body, axis in ((s1, "y"), (s1, "phi"), (s2, "x"), (s2, "phi")):
            m.fix_coordinate(body, axis)
        m.revolute(rod, (L / 2, 0), s1, (0, 0), name="rod_slider1")
        m.revolute(rod, (-L / 2, 0), s2, (0, 0), name="rod_slider2")
        if rod_rate:
            m.set_independent_coordinates("phib")
        m.gravity(g)
        m.add_force(-k * (s1.symbols[0] - L * sp.sin(th0)), s1.symbols[0])
        th, dth = rod.phi + PI / 2, rod.velocities[2]
        out = {}
        m.output("theta", th)
        m.output("dtheta", dth)
    for name, expr in out.items():
        m.output(name, expr)
    return m


DS_SIGNALS = ["theta", "dtheta", "x1", "dx1", "y2", "dy2", "xb", "dxb"]
DS_NAMES = DS_SIGNALS + [f"d({s})/d({p})" for p in ("L", "w0") for s in DS_SIGNALS]
V1 = 2.0 * np.cos(np.pi / 6)      # slider 1's velocity that the joints allow at L = 1, w0 = 2


@pytest.fixture(scope="module")
def double_slider(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ds_initial_velocity")
    models = {"lagrange": _double_slider("lagrange"), "rod-given": _double_slider("maximal", V1),
              "slider-given": _double_slider("maximal", rod_rate=False, name="ds_slider"),
              "slider-given-minimal": _double_slider("minimal", rod_rate=False,
                                                     name="ds_slider_minimal")}
    return {key: generate_fmu(model, output_dir=folder).path for key, model in models.items()}


def _simulate(path, **values):
    with FMURunner(path) as r:
        return r.simulate(values, outputs=DS_NAMES, relative_tolerance=TIGHT,
                          output_interval=0.01)


@pytest.mark.parametrize("variant", ["rod-given", "slider-given", "slider-given-minimal"])
def test_double_slider_started_moving(double_slider, variant):
    ref, res = _simulate(double_slider["lagrange"]), _simulate(double_slider[variant])
    # by hand: x1 = L sin(theta), y2 = L cos(theta), so dx1 = L cos(theta) w0, ...
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    for name, value in {"dtheta": 2.0, "dx1": 2.0 * c, "dy2": -2.0 * s, "dxb": c,
                        "d(dx1)/d(L)": 2.0 * c, "d(dx1)/d(w0)": c, "d(dy2)/d(w0)": -s,
                        "d(dtheta)/d(w0)": 1.0, "d(dtheta)/d(L)": 0.0}.items():
        assert res[name][0] == pytest.approx(value, rel=1e-12, abs=1e-14), name
        assert ref[name][0] == pytest.approx(value, rel=1e-12, abs=1e-14), name
    _compare(ref, res, DS_NAMES)


def test_a_given_dependent_velocity_the_joints_do_not_allow(double_slider):
    """At generation, with the nominal parameters; at initialisation, with others."""
    with pytest.raises(ModelDefinitionError) as exc:
        build_system(_double_slider("maximal", v1=1.0))
    message = str(exc.value)
    assert message.startswith("body 'slider1' coordinate x (x1): the initial velocity is "
                              "given as 1, but the velocity constraints give 1.732050808 at the nominal "
                              "parameters"), message
    assert "dependent coordinate (its velocity follows from those of phib)" in message
    with FMURunner(double_slider["rod-given"]) as r:
        allowed = r.simulate({"L": 1.5, "v1": 1.5 * V1}, outputs=["dx1"])
        assert allowed["dx1"][0] == pytest.approx(1.5 * V1, rel=1e-12)
        # v1 is no longer what the joints allow at w0 = 1
        with pytest.raises(SimulationError) as exc:
            r.simulate({"w0": 1.0}, outputs=["dx1"])
    assert ("initial assembly: body 'slider1' coordinate x (x1): the initial velocity is "
            "given as 1.732050808, but the velocity constraints give 0.8660254038 at t = 0") \
        in str(exc.value), str(exc.value)


def test_initial_velocity_of_a_fixed_coordinate():
    with pytest.raises(ModelDefinitionError, match=r"body 'slider1': the initial velocity of "
                       r"phi \(phi1\) is given as 1, but the coordinate is fixed"):
        build_system(_double_slider("maximal", slider1_omega=1))
    build_system(_double_slider("maximal", slider1_omega=0))     # zero is what it is


def test_the_minimal_form_keeps_a_given_velocity_independent():
    """Its states are the coordinates whose velocity is given, where the joints allow."""
    def states(model):
        system = build_system(model)
        return [system.constraints.coordinates[i].name for i in system.reduced_coordinates]
    assert states(_double_slider("minimal", rod_rate=False)) == ["x1"]
    assert states(_double_slider("minimal")) == ["phib"]     # declared


def test_initial_velocity_needs_three_entries():
    m = MultibodyModel("bad")
    with pytest.raises(ModelDefinitionError, match="initial_velocity needs 3 entries"):
        m.body("a", mass=1, inertia=1, x0=0, y0=0, initial_velocity=(1, 2))
