"""Checks against something independent of the FMU's own solver (issue 19 item 9):
another formulation of the same mechanism, hand-derived statics and energy
balances, a reference integrated by scipy on a hand-written right-hand side,
what the FMU returns through FMI against what its modelDescription.xml says,
and unit conversions against hand values.

The tests that compare an FMU with itself (Co-Simulation against Model
Exchange, scipy on the FMU's right-hand side) are marked ``solver_check``."""
import ctypes

import fmpy
import numpy as np
import pytest
import sympy as sp
from fmpy.fmi2 import FMU2Model
from scipy.integrate import cumulative_trapezoid, solve_ivp

import reference_double_slider as ref
from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator import ModelDefinitionError, MultibodyModel
from codesign.generator.build import generate_fmu
from codesign.generator.loading import load_model
from codesign.generator.units import canonical_name, normalize, parse
from codesign.optimizer import FMURunner, SimulationError

LOADER = ROOT / "fmus" / "loader.py"
CHAIN = ROOT / "fmus" / "chain.py"


# ---- the loader in minimal and in maximal coordinates ------------------------------------
@pytest.fixture(scope="module")
def loader_forms(build_fmu):
    runners = {v: FMURunner(build_fmu(LOADER, v, "none").path) for v in ("nominal", "minimal")}
    yield runners
    for r in runners.values():
        r.close()


def shared_signals(runners):
    """Variables both forms compute (coordinates, velocities, controller states, the
    cost, outputs, multipliers), without the constraint norms (the minimal form
    holds them at its Newton tolerance, the maximal one to its Baumgarte drift) and
    the drawing's points (they repeat the coordinates; a pin on the ground is zero to
    the drift)."""
    a, b = (r.variables for r in runners.values())
    return [n for n, v in a.items() if n in b and v.causality in ("output", "local")
            and b[n].causality in ("output", "local")
            and not n.startswith(("der(", "cs_", "constraint_", "visual."))]


def largest_relative_difference(a, b, names):
    errors = {n: float(np.max(np.abs(a[n] - b[n])) / max(np.max(np.abs(b[n])), 1e-300))
              for n in names}
    worst = max(errors, key=errors.get)
    return errors[worst], worst


# DOP853 at rtol 1e-12 on both: largest difference 1.7e-12 of the signal's size (xc2),
# 1e-12 (dth7), 4e-13 (the multipliers); at 1e-10, 1.3e-9
LOADER_FORMS_BOUND = 1e-10


def test_loader_minimal_and_maximal_forms_agree(loader_forms):
    """Coordinate partitioning (only th7, its rate, the controller and J integrated)
    against the index-1 KKT form with Baumgarte stabilisation: every shared signal
    within 1e-10 of its size.  A 1e-6 change of one body's mass on one side exceeds
    that bound by far, so the bound tells a wrong model from a right one."""
    names = shared_signals(loader_forms)
    assert len(names) > 80 and {"th7", "dth7", "x5", "dy9", "J", "u", "lambda_A_y"} <= set(names)
    kw = dict(outputs=names, relative_tolerance=1e-12, output_interval=0.05, path="cs-dop853")
    minimal = loader_forms["minimal"].simulate(**kw)
    maximal = loader_forms["nominal"].simulate(**kw)
    assert maximal["time"][-1] == pytest.approx(3.0)
    error, worst = largest_relative_difference(minimal, maximal, names)
    assert error < LOADER_FORMS_BOUND, (worst, error)
    m7 = float(loader_forms["minimal"].parameters["m7"].start)
    heavier = loader_forms["minimal"].simulate({"m7": m7 * (1 + 1e-6)}, **kw)
    error, worst = largest_relative_difference(heavier, maximal, names)
    assert error > 100 * LOADER_FORMS_BOUND, (worst, error)


# ---- the probed nominals reach the FMU ---------------------------------------------------------
def xml_nominals(path):
    md = fmpy.read_model_description(str(path))
    states = [d.variable.derivative for d in md.derivatives]
    return [s.name for s in states], [float(s.nominal) for s in states]


def fmi_nominals(path, unzip_dir):
    """fmi2GetNominalsOfContinuousStates after initialisation (Model Exchange)."""
    md = fmpy.read_model_description(str(path))
    fmu = FMU2Model(guid=md.guid, unzipDirectory=fmpy.extract(str(path), str(unzip_dir)),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="nominals")
    fmu.instantiate()
    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        nx = md.numberOfContinuousStates
        values = (ctypes.c_double * nx)()
        fmu.getNominalsOfContinuousStates(values, nx)
        fmu.terminate()
    finally:
        fmu.freeInstance()
    return list(values)


def test_probed_nominals_are_what_the_fmu_returns(build_fmu, tmp_path):
    """nominals='probe': each state's nominal in modelDescription.xml is its largest
    |x(t)| at the nominal design (here against a separate DOP853 run at 1e-10;
    measured within 6e-6), and fmi2GetNominalsOfContinuousStates returns exactly
    the XML's values, for the probed FMU and for the declared one."""
    declared = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "none").path
    probed = generate_fmu(load_model(DOUBLE_SLIDER, "lagrange-pd"), sensitivities="none",
                          output_dir=tmp_path / "probe", nominals="probe").path
    names, declared_xml = xml_nominals(declared)
    probed_names, probed_xml = xml_nominals(probed)
    assert probed_names == names == ["theta", "dtheta", "J"]
    assert declared_xml == [1.0, 1.0, 0.01]
    for path, xml, where in ((declared, declared_xml, "d"), (probed, probed_xml, "p")):
        assert fmi_nominals(path, tmp_path / where) == xml, path
    with FMURunner(probed) as r:
        res = r.simulate(outputs=names, relative_tolerance=1e-10, output_interval=0.002,
                         path="cs-dopri")
    sizes = [float(np.max(np.abs(res[n]))) for n in names]
    assert probed_xml == pytest.approx(sizes, rel=1e-4)
    assert all(abs(p / d - 1) > 0.2 for p, d in zip(probed_xml, declared_xml))


# ---- auto: Dormand-Prince -> Rosenbrock on a stiff design -------------------------------------
# a closed-loop pole near -1e6 1/s: the explicit method's stability limit (h ~ 3e-6 s)
# needs ~3e5 steps per second, past cs_max_steps (1e5 per communication step)
STIFF = {"a1": 1e10, "a2": 1e6, "c2": 1e9}


def test_auto_falls_back_to_rosenbrock_on_a_stiff_design(build_fmu):
    """The runner's 'auto' path: Dormand-Prince fails its step limit, Rosenbrock
    succeeds, and agrees with scipy Radau at 1e-12 on the hand-written double
    slider (tests/reference_double_slider.py, generic controller)."""
    path = build_fmu(DOUBLE_SLIDER, "lagrange-generic", "all").path
    states = ["theta", "dtheta", "xc1", "xc2", "J"]
    with FMURunner(path, path="cs-dopri") as r, pytest.raises(SimulationError, match="cs_max_steps"):
        r.simulate(STIFF, outputs=states, relative_tolerance=1e-8, output_interval=1.0)
    with FMURunner(path, path="auto") as r:
        res = r.simulate(STIFF, outputs=states, relative_tolerance=1e-8, output_interval=1.0)
        assert r.last_path == "cs-rosenbrock"
    P = dict(ref.SET_A, **STIFF)
    sol = solve_ivp(ref.rhs, (0.0, 2.0), [P["theta0"], 0.0, 0.0, 0.0, 0.0], method="Radau",
                    t_eval=res["time"], rtol=1e-12, atol=1e-14, args=(P, "generic"))
    assert sol.success, sol.message
    assert np.allclose(res["time"], [0.0, 1.0, 2.0])
    for i, name in enumerate(states):
        scale = np.max(np.abs(sol.y[i]))
        assert np.max(np.abs(res[name] - sol.y[i])) < 1e-6 * scale, name


# ---- the chain's energy ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def chain(build_fmu):
    with FMURunner(build_fmu(CHAIN, "n4", "none").path) as r:
        yield r


def test_chain_energy_falls_by_the_damper_work(chain):
    """Released at rest along +x (y = 0): E(0) = 0 by hand.  With the joint dampers
    the energy never rises (a rise up to 1e-8 of m g n^2 l / 2 per output step, the
    solver's; measured: none, the largest change -1.5e-8 J), and what it loses is
    the dampers' work int c sum (w_i - w_{i-1})^2 dt from the angular rates
    (trapezoid on 1 ms; measured 1.3e-4 J of 25.7 J)."""
    n, c = 4, float(chain.parameters["c"].start)
    rates = [f"dphi{i}" for i in range(1, n + 1)]
    res = chain.simulate(outputs=["energy", *rates], relative_tolerance=1e-10,
                         output_interval=0.001)
    e = res["energy"]
    scale = 9.81 * n**2 / 2          # m g times the sum of the link centres' drops
    assert e[0] == pytest.approx(0.0, abs=1e-12)
    assert np.max(np.diff(e)) <= 1e-8 * scale
    w = np.column_stack([res[r] for r in rates])
    relative = np.diff(np.column_stack([np.zeros(len(w)), w]), axis=1)
    work = cumulative_trapezoid(c * np.sum(relative**2, axis=1), res["time"], initial=0.0)
    assert work[-1] > 0.2 * scale                       # it does dissipate
    assert np.max(np.abs(e - e[0] + work)) < 2e-5 * work[-1]


def test_chain_energy_is_conserved_without_damping(chain):
    """c = 0: the energy stays at E(0) = 0 to the integration error (measured 1.5e-6 J
    at rtol 1e-10, 2.5e-3 J at 1e-6), while the chain falls through ~4 m."""
    res = chain.simulate({"c": 0.0}, outputs=["energy", "y_end"], relative_tolerance=1e-10,
                         output_interval=0.01)
    assert np.ptp(res["y_end"]) > 3.0
    assert np.max(np.abs(res["energy"])) < 1e-7 * 9.81 * 4**2 / 2


# ---- multipliers against hand-derived statics --------------------------------------------------
def test_multipliers_of_a_held_rod_are_the_static_forces(tmp_path):
    """A rod (mass m, length L) pinned to the ground at one end and held horizontal
    by an angle driver, a bob (3 m) hanging from its tip: at rest, by hand,
    the pin's force on the ground (its first body) is -(m + 3 m) g in y, the tip
    pin's force on the rod -3 m g, the driver's torque on the rod
    m g L/2 + 3 m g L, and no x components.  (The bob's angle -pi/2 is written with
    sympy's pi, which the C code spells as a literal.)"""
    m = MultibodyModel("held_rod", "a rod held horizontal, a bob at its tip", stop_time=1.0,
                       tolerance=1e-8)
    mass = m.parameter("m", 2.0, unit="kg", positive=True)
    L = m.parameter("L", 0.8, unit="m", positive=True)
    g = m.parameter("g", 9.81, unit="m/s2")
    rod = m.body("rod", mass=mass, inertia=mass * L**2 / 12, x0=L / 2, y0=0, phi0=0,
                 coordinates=("x", "y", "phi"))
    bob = m.body("bob", mass=3 * mass, inertia=0.01, x0=L, y0=-0.5, phi0=-sp.pi / 2,
                 coordinates=("xb", "yb", "phib"))
    m.revolute(m.ground, (0, 0), rod, (-L / 2, 0), name="pin")
    m.revolute(rod, (L / 2, 0), bob, (-0.5, 0), name="tip")
    m.angle_driver(rod, sp.Integer(0), name="hold")
    m.gravity(g)
    built = generate_fmu(m, sensitivities="none", output_dir=tmp_path)
    names = ["lambda_pin_x", "lambda_pin_y", "lambda_tip_x", "lambda_tip_y", "lambda_hold_angle"]
    with FMURunner(built.path) as r:
        for mv, Lv, gv in ((2.0, 0.8, 9.81), (0.5, 1.5, 1.62)):
            res = r.simulate({"m": mv, "L": Lv, "g": gv}, outputs=names + ["phib", "yb"],
                             relative_tolerance=1e-10, output_interval=0.1)
            weight = mv * gv
            expected = {"lambda_pin_x": 0.0, "lambda_pin_y": -4 * weight, "lambda_tip_x": 0.0,
                        "lambda_tip_y": -3 * weight,
                        "lambda_hold_angle": weight * Lv / 2 + 3 * weight * Lv}
            for name, value in expected.items():
                assert np.max(np.abs(res[name] - value)) < 1e-9 * 4 * weight * max(Lv, 1), name
            assert np.max(np.abs(res["phib"] + np.pi / 2)) < 1e-12        # at rest
            assert np.max(np.abs(res["yb"] + 0.5)) < 1e-12


# ---- units -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("unit,factor,exponents", [
    ("N", 1.0, {"kg": 1, "m": 1, "s": -2}),
    ("N.m", 1.0, {"kg": 1, "m": 2, "s": -2}),
    ("N.m.s/rad", 1.0, {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    ("N.m/(rad.s)", 1.0, {"kg": 1, "m": 2, "s": -3, "rad": -1}),
    ("m/s2", 1.0, {"m": 1, "s": -2}),
    ("m2/s", 1.0, {"m": 2, "s": -1}),
    ("s-2", 1.0, {"s": -2}),
    ("mm^2", 1e-6, {"m": 2}),
    ("g.cm/s2", 1e-5, {"kg": 1, "m": 1, "s": -2}),           # the dyne
    ("deg/ms", np.pi / 180 / 1e-3, {"rad": 1, "s": -1}),
    ("kg m2", 1.0, {"kg": 1, "m": 2}),
    ("W/Hz", 1.0, {"kg": 1, "m": 2, "s": -2}),                 # a joule
    ("Pa*m2", 1.0, {"kg": 1, "m": 1, "s": -2}),                # a newton
    ("(N)/(m)", 1.0, {"kg": 1, "s": -2}),
    ("1", 1.0, {}),
    ("rad/rad", 1.0, {}),
])
def test_unit_factors_and_exponents_by_hand(unit, factor, exponents):
    f, e = parse(unit)
    assert f == pytest.approx(factor, rel=1e-15) and e == exponents


def test_canonical_names_and_normalized_units():
    assert canonical_name({"kg": 1, "m": 2, "s": -2}) == "kg.m2/s2"
    assert canonical_name({"m": 1, "s": -1, "rad": -1}) == "m/(s.rad)"
    assert canonical_name({"s": -1}) == "1/s"
    assert canonical_name({}) == "1"
    # a sensitivity's unit (v)/(p) is reduced; a plain one keeps its spelling
    assert normalize("(N.m)/(m)") == "kg.m/s2"
    assert normalize("(rad)/(N.m/rad)") == "s2.rad2/(kg.m2)"
    assert normalize("(m)/(m)") is None
    assert normalize("N.m/rad") == "N.m/rad" and normalize(None) is None


def test_unknown_unit_is_a_model_error_naming_it():
    with pytest.raises(ModelDefinitionError, match=r"unit 'kN\.m': 'kN' is not a known unit"):
        parse("kN.m")
