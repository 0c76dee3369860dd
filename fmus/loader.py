"""Construction loader (thesis chapter 6): the large example.

Specification: docs/models/loader.md, followed exactly.  Nine bodies (the
ground counted) in maximal coordinates, revolute joints O, F, P, A, T, C, B,
L, H, two translational joints (lift and tilt cylinders), a quintic boom
driver th2 = dth s(t/tf); the tilt actuator force f = -u acts along the tilt
axis; a strictly proper second-order controller (c2 s + c1)/(s^2 + a2 s + a1)
regulates the bucket angle th7 to 0.  Design variables: the tilt cylinder's
ground pin (x_A, y_A) and the controller (a1, a2, c1, c2).

Variants: VARIANTS at the end, each with its description.
"""
import math

import sympy as sp

from codesign.generator import MultibodyModel, StateSpaceController, Variant, quintic_blend

# Table: bodies at t = 0 (mass kg, inertia kg m^2, x0 m, y0 m, th0 rad); body 1 is the ground
BODIES = {
    2: ("boom", 1437.68, 731.00, 1.34, -0.764, 0.0),
    3: ("tilt_barrel", 148.96, 19.51, 0.930927630, -0.015541494, 0.026),
    4: ("tilt_cylinder", 99.46, 14.67, 1.519728559, -0.000229219, 0.026),
    5: ("bell_crank", 322.434, 48.20, 1.85, -0.649, 0.0),
    6: ("link", 88.61, 10.85, 1.98, -1.33, -0.173),
    7: ("bucket", 1910.11, 764.39, 3.00, -1.56, 0.0),
    8: ("lift_cylinder", 203.92, 34.26, 0.789, -0.829, -0.207094082),
    9: ("lift_barrel", 204.292, 27.82, 0.413, -0.750, -0.207094082),
}
A_NOMINAL = (0.4211, -0.0288)
TILT_ANGLE = 0.026
# joint points at t = 0 (global); A is the design variable
POINTS = {
    "O": (0.0, 0.0),
    "F": (-0.027384648, -0.657472374),
    "P": (1.327247904, -0.942089320),
    "A": A_NOMINAL,
    "T": (1.920593029, 0.010195606),
    "C": (1.82, -0.72),
    "B": (1.556418702, -1.255980515),
    "L": (2.403581298, -1.404019485),
    "H": (2.62, -1.80),
}
# revolute joints: (name, body i, body j) with the point of the table
REVOLUTES = [("O", 1, 2), ("F", 1, 9), ("P", 8, 2), ("A", 1, 3), ("T", 4, 5), ("C", 5, 2),
             ("B", 5, 6), ("L", 6, 7), ("H", 7, 2)]


def local_point(body, point):
    """s' = A(th0)^T (P - r0), from the tables (computed, as the spec asks)."""
    if body == 1:
        return point
    _, _, _, x0, y0, th0 = BODIES[body]
    dx, dy = point[0] - x0, point[1] - y0
    c, s = math.cos(th0), math.sin(th0)
    return (c * dx + s * dy, -s * dx + c * dy)


def _loader(name, description, energy_audit=False, form="maximal"):
    m = MultibodyModel(name, description, stop_time=None, tolerance=1e-8, baumgarte=(10.0, 10.0),
                       form=form)
    # the sensitivities span many orders (d(dy4)/d(a2) ~ 1e-6 against nominal(v)/nominal(p)
    # ~ 1e-3): measure every state's size in a probe simulation at the nominal design
    m.nominals = "probe"
    g = m.parameter("g", 9.81, unit="m/s2", description="gravity in -y")
    tf = m.parameter("tf", 3.0, unit="s", positive=True, description="end of the driver and of the run")
    dth = m.parameter("dth", math.pi / 4, unit="rad", display_unit="deg", description="boom rise")
    R = m.parameter("R", 2e-13, unit="N-2", nonnegative=True, description="weight of u^2 in the cost")
    m.stop_time = tf
    x_A = m.design_variable("x_A", A_NOMINAL[0], (0.32, 0.52), unit="m",
                            description="x of the tilt cylinder's ground pin A")
    y_A = m.design_variable("y_A", A_NOMINAL[1], (-0.13, 0.07), unit="m",
                            description="y of the tilt cylinder's ground pin A")
    a1 = m.design_variable("a1", 7.4e4, (1e4, 3e5), unit="s-2", description="controller Ac[1,0] = -a1")
    a2 = m.design_variable("a2", 410.0, (100.0, 2000.0), unit="s-1", description="controller Ac[1,1] = -a2")
    c1 = m.design_variable("c1", 5.1e11, (5e10, 2e12), unit="N/(rad.s2)", description="controller Cc[0]")
    c2 = m.design_variable("c2", 1.4e10, (2e9, 1e11), unit="N/(rad.s)", description="controller Cc[1]")

    bodies = {}
    e_t = (sp.cos(TILT_ANGLE), sp.sin(TILT_ANGLE))
    for i, (bname, mass, inertia, x0, y0, th0) in BODIES.items():
        mi = m.parameter(f"m{i}", mass, unit="kg", positive=True, description=f"mass of the {bname}")
        Ii = m.parameter(f"I{i}", inertia, unit="kg.m2", positive=True,
                         description=f"inertia of the {bname} about its centre of mass")
        if i in (3, 4):
            # on the tilt axis through A: A + 0.510 e_t and A + 1.099 e_t (the spec's guess;
            # the FMU re-assembles when A moves)
            dist = 0.510 if i == 3 else 1.099
            x0, y0 = x_A + dist * e_t[0], y_A + dist * e_t[1]
        # nominals scaled to the sizes: the bucket is held within mrad of level
        nominals = (1.0, 1.0, 0.01) if i == 7 else (1.0, 1.0, 1.0)
        velocity_nominals = (1.0, 1.0, 0.1) if i == 7 else (1.0, 1.0, 1.0)
        bodies[i] = m.body(bname, mass=mi, inertia=Ii, x0=x0, y0=y0, phi0=th0,
                           coordinates=(f"x{i}", f"y{i}", f"th{i}"), nominals=nominals,
                           velocity_nominals=velocity_nominals)
    bodies[1] = m.ground
    for jname, i, j in REVOLUTES:
        P = POINTS[jname]
        si = (x_A, y_A) if jname == "A" else local_point(i, P)
        sj = local_point(j, P)
        m.revolute(bodies[i], si, bodies[j], sj, name=jname)
    m.translational(bodies[9], bodies[8], axis=(1, 0), name="lift")
    m.translational(bodies[3], bodies[4], axis=(1, 0), name="tilt")
    driver = m.angle_driver(bodies[2], quintic_blend(m.time, 0, tf, 0, dth, model=m),
                            name="driver")
    m.set_independent_coordinates("th7")
    m.gravity(g)

    th7, dth7 = bodies[7].phi, bodies[7].velocities[2]
    ctrl = m.add_controller(StateSpaceController.controllable_canonical(
        "xc", input=th7, denominator=[a1, a2], numerator=[c1, c2], feedthrough=0,
        # scaled by the force they cause: u ~ 1e4 N, so xc1 ~ 1e4 N / c1, xc2 ~ 1e4 N / c2
        state_nominals=[1e4 / 5.1e11, 1e4 / 1.4e10]))
    u = ctrl.output
    f = -u
    m.actuator(bodies[3], bodies[4], f, axis=(1, 0))

    r_T = m.position(bodies[4], local_point(4, POINTS["T"]))
    d_tilt = r_T - sp.Matrix([x_A, y_A])
    L_tilt = sp.sqrt(d_tilt[0]**2 + d_tilt[1]**2)
    r_P = m.position(bodies[8], local_point(8, POINTS["P"]))
    d_lift = r_P - sp.Matrix(POINTS["F"])
    L_lift = sp.sqrt(d_lift[0]**2 + d_lift[1]**2)

    for k, nm in enumerate(("x1", "y1", "th1")):
        m.output(nm, 0, unit="rad" if k == 2 else "m", description="ground coordinate (fixed)")
    m.output("u", u, unit="N", description="controller output; u > 0 pulls the piston in")
    m.output("f", f, unit="N", description="tilt actuator extension force f = -u")
    m.output("L_tilt", L_tilt, unit="m", description="tilt actuator length, pin A to pin T")
    m.output("L_lift", L_lift, unit="m", description="lift actuator length, pin F to pin P")
    m.output("energy", m.kinetic_energy() + m.potential_energy(), unit="J",
             description="kinetic + potential energy of the linkage")
    driver_torque = driver.multiplier("angle")
    m.output("driver_torque", driver_torque, unit="N.m",
             description="the driver's multiplier: the torque the lift cylinders supply")
    m.cost("J", th7**2 + dth7**2 + R * u**2, nominal=1e-4,
           description="integral of th7^2 + dth7^2 + R u^2")
    if energy_audit:
        m.cost("W_driver", driver_torque * bodies[2].velocities[2], unit="J", nominal=1e4,
               description="work of the driver torque")
        m.cost("W_tilt", f * m.velocity_of(L_tilt), unit="J", nominal=1e4,
               description="work of the tilt actuator force")
    return m


def nominal():
    """The loader of the spec: 6 design variables, cost J."""
    return _loader("loader", "Construction loader linkage (thesis ch. 6), bucket levelling")


def energy_audit():
    """The loader plus the work integrals of driver and actuator (energy balance)."""
    return _loader("loader_energy_audit", "Construction loader with work integrals",
                   energy_audit=True)


def minimal():
    """The same loader in minimal coordinates: only th7 and dth7 (and the controller
    and cost) are integrated; the other coordinates follow from the constraints."""
    return _loader("loader_minimal", "Construction loader, minimal-coordinate form",
                   form="minimal")


VARIANTS = {
    "nominal": Variant(nominal, """The loader of docs/models/loader.md in maximal
        coordinates: nine bodies (the ground counted), a quintic boom driver, and a tilt cylinder whose force comes
        from a strictly proper second-order controller that keeps the bucket level; cost
        J = int th7^2 + dth7^2 + R u^2. Design variables x_A, y_A (the tilt cylinder's ground
        pin) and a1, a2, c1, c2 (the controller)."""),
    "minimal": Variant(minimal, """The same loader in minimal coordinates: only the bucket
        angle th7, its rate, the controller states and J are integrated, the other
        coordinates follow from the constraints at every evaluation. Design variables x_A,
        y_A, a1, a2, c1, c2."""),
    "energy-audit": Variant(energy_audit, """The nominal loader plus the work integrals of
        the driver torque (W_driver) and of the tilt actuator force (W_tilt), for the energy
        balance check. Design variables x_A, y_A, a1, a2, c1, c2."""),
}
