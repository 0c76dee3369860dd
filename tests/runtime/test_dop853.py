"""The embedded DOP853 (cs_solver = 3, issue 17 item 1): its order of
convergence and that of its dense output against the exact solution of a
pendulum (Jacobi elliptic functions), its sensitivities against finite
differences of its own runs, and the FMU state saved mid-run (while the
integrator is ahead, its 8-vector interpolant part of the state) continuing
bit for bit."""
import mpmath
import numpy as np
import pytest
import sympy as sp

from conftest import DOUBLE_SLIDER
from codesign.generator import LagrangianModel
from codesign.generator.build import generate_fmu
from test_fmi_interoperability import Loaded, run_cs

DOP853 = 3
G, L0, TH0 = 9.81, 1.0, 1.2      # a large amplitude: far from the linear pendulum
STOP = 2.0


def pendulum():
    m = LagrangianModel("pendulum_exact", "pendulum with an exact solution", stop_time=STOP,
                        tolerance=1e-8)
    mass = m.parameter("m", 1.0, positive=True)
    g = m.parameter("g", G)
    length = m.design_variable("L", L0, (0.5, 2.0), positive=True)
    th0 = m.design_variable("th0", TH0, (0.1, 2.0))
    _, dth = m.coordinate("th", initial=th0)
    th = m.coordinates[0].symbol
    m.set_kinetic_energy(mass * length**2 * dth**2 / 2)
    m.set_potential_energy(-mass * g * length * sp.cos(th))
    return m


def exact(t, length=L0, th0=TH0):
    """theta, dtheta of the pendulum released at rest from th0:
    sin(theta / 2) = k sn(K - w t | k^2), k = sin(th0 / 2), w = sqrt(g / L),
    in 30 digits (in double precision the arcsine near sn = 1 leaves ~1e-12)."""
    with mpmath.workdps(30):
        k, w = mpmath.sin(mpmath.mpf(th0) / 2), mpmath.sqrt(mpmath.mpf(G) / length)
        m = k * k
        rows = []
        for ti in np.atleast_1d(t):
            u = mpmath.ellipk(m) - w * mpmath.mpf(float(ti))
            rows.append([float(2 * mpmath.asin(k * mpmath.ellipfun("sn", u, m=m))),
                         float(-2 * k * w * mpmath.ellipfun("cn", u, m=m))])
    return np.array(rows) if np.ndim(t) else np.array(rows[0])


@pytest.fixture(scope="module")
def pendulum_fmu(tmp_path_factory):
    built = generate_fmu(pendulum(), "all", output_dir=tmp_path_factory.mktemp("pendulum"))
    return Loaded(built.path, tmp_path_factory.mktemp("pendulum_x"))


@pytest.fixture(scope="module")
def slider(build_fmu, tmp_path_factory):
    return Loaded(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path,
                  tmp_path_factory.mktemp("slider"))


def fixed_step_run(fmu, h, grid, interpolate=True):
    """DOP853 with every step h (the tolerance so loose that no step is
    rejected or shortened, cs_max_step = cs_initial_step = h); theta, dtheta at
    the communication points `grid` (from its dense output between steps)."""
    inst = fmu.instance("CoSimulation")
    inst.setupExperiment(startTime=0.0, stopTime=STOP)
    inst.setInteger([fmu.vr["cs_solver"]], [DOP853])
    inst.setReal([fmu.vr[n] for n in ("cs_rtol", "cs_atol_scale", "cs_max_step",
                                       "cs_initial_step")], [0.5, 1e12, h, h])
    inst.setBoolean([fmu.vr["cs_interpolate"]], [interpolate])
    inst.enterInitializationMode()
    inst.exitInitializationMode()
    out, t = [], 0.0
    for t_next in grid:
        inst.doStep(t, t_next - t)
        out.append(inst.getReal([fmu.vr["th"], fmu.vr["dth"]]))
        t = t_next
    stats = inst.getInteger([fmu.vr[n] for n in ("cs_steps", "cs_rejected_steps",
                                                  "cs_rhs_evaluations")])
    inst.freeInstance()
    return np.array(out), stats


def test_order_eight_at_the_steps(pendulum_fmu):
    """Fixed steps h = 2/10 .. 2/24 ending on the stop time: the error at the
    end falls as h^8 (the least-squares slope of log error over log h: 8.6;
    below ~1e-11 the rounding of the method's large coefficients shows)."""
    counts = [10, 12, 14, 16, 20, 24]
    errors = []
    for n in counts:
        x, (steps, rejected, evals) = fixed_step_run(pendulum_fmu, STOP / n, [STOP])
        assert (steps, rejected) == (n, 0)
        # 12 per step and f at the start; the communication point ends a step,
        # so no interpolant is formed
        assert evals == 12 * n + 1, evals
        errors.append(np.max(np.abs(x[-1] - exact(STOP))))
    order = np.polyfit(np.log(STOP / np.array(counts)), np.log(errors), 1)[0]
    assert 7.5 < order < 9.5, (errors, order)


def test_dense_output_of_order_seven_at_communication_points(pendulum_fmu):
    """Communication points inside the steps (0.073, 0.143, ...; steps of
    2/5 .. 2/20): the interpolated states converge at least as h^7 (measured
    slope 8.0: the interpolant's error is local), and each step that covers
    points costs 3 right-hand sides more, once."""
    grid = np.arange(1, 29) * 0.07 + 0.003
    counts = [5, 8, 10, 16, 20]
    errors = []
    for n in counts:
        h = STOP / n
        x, (steps, rejected, evals) = fixed_step_run(pendulum_fmu, h, grid)
        covering = len({int(t // h) for t in grid})
        assert rejected == 0 and evals == 12 * steps + 1 + 3 * covering, (evals, steps, covering)
        errors.append(np.max(np.abs(x - exact(grid))))
    order = np.polyfit(np.log(STOP / np.array(counts)), np.log(errors), 1)[0]
    assert order > 6.5, (errors, order)


def test_interpolated_and_stepped_communication_points_agree(pendulum_fmu):
    """At rtol 1e-10 the states at the communication points from the dense
    output (steps past them) and from steps that end on them are both within
    a few tolerances of the exact solution."""
    grid = np.linspace(0.05, STOP, 40)
    errors = {}
    for interpolate in (True, False):
        inst = pendulum_fmu.instance("CoSimulation")
        inst.setupExperiment(startTime=0.0, stopTime=STOP)
        inst.setInteger([pendulum_fmu.vr["cs_solver"]], [DOP853])
        inst.setReal([pendulum_fmu.vr["cs_rtol"]], [1e-10])
        inst.setBoolean([pendulum_fmu.vr["cs_interpolate"]], [interpolate])
        inst.enterInitializationMode()
        inst.exitInitializationMode()
        t, out = 0.0, []
        for t_next in grid:
            inst.doStep(t, t_next - t)
            out.append(inst.getReal([pendulum_fmu.vr["th"], pendulum_fmu.vr["dth"]]))
            t = t_next
        errors[interpolate] = np.max(np.abs(np.array(out) - exact(grid)) / (1 + np.abs(exact(grid))))
        inst.freeInstance()
    assert errors[True] < 10 * 1e-10 and errors[False] < 10 * 1e-10, errors


def sensitivity_errors(fmu, solver):
    """{design variable: the largest error of its sensitivity states} of a run
    of `solver` at rtol 1e-10 on the double slider, against
    Richardson-extrapolated central differences of the states of runs at p -+
    1e-4 and 0.5e-4 of its range (at rtol 1e-12), at 20 points over 2 s, each
    sensitivity scaled by its size."""
    base = [s.name for s in fmu.states if not s.name.startswith("d(")]
    design = [v.name for v in fmu.md.modelVariables
              if v.causality == "parameter" and v.min is not None and v.nominal is not None]

    def run_at(rtol, params=None):
        inst = fmu.instance("CoSimulation")
        inst.setupExperiment(startTime=0.0, stopTime=2.0)
        if params:
            inst.setReal([fmu.vr[k] for k in params], list(params.values()))
        inst.setInteger([fmu.vr["cs_solver"]], [solver])
        inst.setReal([fmu.vr["cs_rtol"]], [rtol])
        inst.enterInitializationMode()
        inst.exitInitializationMode()
        rows, t = [], 0.0
        for k in range(1, 21):
            inst.doStep(t, 0.1)
            t = 0.1 * k
            rows.append(inst.getReal([fmu.vr[n] for n in base]
                                     + [fmu.vr[f"d({n})/d({p})"] for p in design for n in base]))
        inst.freeInstance()
        return np.array(rows)

    nb = len(base)
    X = run_at(1e-10)
    errors = {}
    for j, p in enumerate(design):
        var = fmu.var[p]
        value, delta = float(var.start), 1e-4 * (float(var.max) - float(var.min))
        central = [(run_at(1e-12, {p: value + d})[:, :nb] - run_at(1e-12, {p: value - d})[:, :nb])
                   / (2 * d) for d in (delta, delta / 2)]
        fd = (4 * central[1] - central[0]) / 3          # Richardson: O(delta^4)
        S = X[:, nb * (j + 1):nb * (j + 2)]
        scale = np.maximum(np.max(np.abs(fd), axis=0), 1e-6)
        errors[p] = float(np.max(np.abs(S - fd) / scale))
    return errors


def test_sensitivities_match_finite_differences(slider):
    """The double slider (5 design variables): every sensitivity state of a
    DOP853 run at rtol 1e-10 against finite differences (sensitivity_errors)."""
    errors = sensitivity_errors(slider, DOP853)
    assert max(errors.values()) < 1e-8, errors          # measured 6e-11 .. 1.2e-10


@pytest.mark.parametrize("stop_time", [None, 2.0])
def test_fmu_state_round_trip_continues_bit_for_bit(slider, stop_time):
    """Get/set and serialize/deserialize an FMU state mid-run with DOP853;
    with a stop time it is taken while the integrator is ahead of the
    communication point (its interpolant, 8 vectors, is part of the state)."""
    fmu = slider
    names = ["theta", "dtheta", "J", "d(J)/d(Kp)", "d(theta)/d(L)"]
    a = fmu.instance("CoSimulation", "a")
    a.start({"Kp": 120.0}, {"cs_solver": DOP853}, stop_time)
    run_cs(a, 0.0, 0.8, 8, names)
    state = a.getFMUstate()
    rest = run_cs(a, 0.8, 2.0, 12, names)
    stats = a.getInteger([fmu.vr["cs_steps"], fmu.vr["cs_rhs_evaluations"]])
    a.setFMUstate(state)
    assert np.array_equal(run_cs(a, 0.8, 2.0, 12, names), rest)
    assert a.getInteger([fmu.vr["cs_steps"], fmu.vr["cs_rhs_evaluations"]]) == stats
    blob = a.serializeFMUstate(state)
    a.freeFMUstate(state)
    b = fmu.instance("CoSimulation", "b")
    b.start()                       # Dormand-Prince, other parameters: all restored
    restored = b.deSerializeFMUstate(blob)
    b.setFMUstate(restored)
    b.freeFMUstate(restored)
    assert b.getInteger([fmu.vr["cs_solver"]]) == [DOP853]
    assert np.array_equal(run_cs(b, 0.8, 2.0, 12, names), rest)
    for inst in (a, b):
        inst.freeInstance()
