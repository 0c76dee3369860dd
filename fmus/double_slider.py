"""Double slider: the thesis's proof-of-concept mechanism (chapter 5).

Specification: docs/models/double_slider.md (set A).  A uniform rod of
length L joins slider 1 (horizontal, spring k and damper c to the wall) and
slider 2 (vertical).  theta is measured from the vertical; a controller
applies the torque u to the rod to track a quintic reference thetad(t).

Variants: VARIANTS at the end, each with its description
(``generate-fmu double_slider --list-variants``).
"""
import sympy as sp

from codesign.generator import (LagrangianModel, MultibodyModel, PDController, StateSpaceController,
                       Variant, quintic_blend)

DESCRIPTION = "Double slider (rod between a horizontal and a vertical slider), set A"
PI = sp.pi.evalf(17)


def _parameters(m):
    """Set A and the structural design variables, on any formulation."""
    P = dict(
        m1=m.parameter("m1", 1.0, unit="kg", description="mass of the horizontal slider", positive=True),
        m2=m.parameter("m2", 1.0, unit="kg", description="mass of the vertical slider", positive=True),
        mb=m.parameter("mb", 0.5, unit="kg", description="mass of the uniform rod", positive=True),
        g=m.parameter("g", 9.81, unit="m/s2", description="gravity, acting in -y"),
        theta0=m.parameter("theta0", PI / 6, unit="rad", display_unit="deg",
                           description="initial rod angle from the vertical"),
        thetaf=m.parameter("thetaf", PI / 2, unit="rad", display_unit="deg",
                           description="final angle of the reference motion"),
        tf=m.parameter("tf", 2.0, unit="s", positive=True,
                       description="end of the reference motion and of the simulation"),
    )
    m.stop_time = P["tf"]
    P["L"] = m.design_variable("L", 1.0, (0.25, 2.5), unit="m", positive=True, description="rod length")
    P["k"] = m.design_variable("k", 100.0, (0.0, 500.0), unit="N/m",
                               description="spring stiffness, slider 1 to the wall")
    P["c"] = m.design_variable("c", 10.0, (0.0, 500.0), unit="N.s/m",
                               description="damper coefficient, slider 1 to the wall")
    return P


def _lagrange(name, description):
    m = LagrangianModel(name, description, tolerance=1e-8)
    P = _parameters(m)
    L, theta0 = P["L"], P["theta0"]
    theta, dtheta = m.coordinate("theta", velocity="dtheta", initial=theta0, initial_velocity=0,
                                 unit="rad", description="rod angle from the vertical")
    x1 = L * sp.sin(theta)                    # slider 1 on the horizontal line
    y2 = L * sp.cos(theta)                    # slider 2 on the vertical line
    xb, yb = L / 2 * sp.sin(theta), L / 2 * sp.cos(theta)   # rod centre of mass
    v = m.velocity_of
    T = (P["m1"] * v(x1)**2 + P["m2"] * v(y2)**2 + P["mb"] * (v(xb)**2 + v(yb)**2)
         + P["mb"] * L**2 / 12 * dtheta**2) / 2
    V = P["g"] * (P["m2"] * y2 + P["mb"] * yb)
    m.set_kinetic_energy(T)
    m.set_potential_energy(V)
    m.add_force(-P["k"] * (x1 - L * sp.sin(theta0)) - P["c"] * v(x1), x1)
    apply_torque = lambda u: m.add_generalized_force(theta, u)  # noqa: E731
    _draw(m, L, x1, y2)
    return m, P, dict(theta=theta, dtheta=dtheta, x1=x1, v1=v(x1), energy=T + V,
                      apply_torque=apply_torque)


def _draw(m, L, x1, y2):
    """The drawing of the Lagrangian form (the multibody form is drawn from its bodies):
    the rod between the two sliders, their rails, and the spring and the damper from
    slider 1 to a wall at x = 1.5 L (where the wall is does not change the force)."""
    m.draw_point("slider1", (x1, 0))
    m.draw_point("slider2", (0, y2))
    m.draw_rod("rod", "slider2", "slider1", width=0.02)
    m.draw_block("slider1", "slider1", width=0.12, height=0.06)
    m.draw_block("slider2", "slider2", width=0.12, height=0.06, angle=PI / 2)
    m.draw_circle("pin1", "slider1", radius=0.015)
    m.draw_circle("pin2", "slider2", radius=0.015)
    wall = 1.5 * L
    m.draw_ground((-0.1 * L, 0), (wall, 0))                    # slider 1's rail
    m.draw_ground((0, -0.1 * L), (0, 1.1 * L))                 # slider 2's rail
    m.draw_ground((wall, -0.1 * L), (wall, 0.1 * L))           # the wall
    m.draw_spring((x1, 0.02), (wall, 0.02))
    m.draw_damper((x1, -0.02), (wall, -0.02))


def _multibody(name, description, form="maximal"):
    """Thesis 5.2.1: three bodies; y1, phi1, x2, phi2 fixed by trivial constraints
    (eliminated), two pins join the rod ends to the sliders."""
    m = MultibodyModel(name, description, tolerance=1e-8, form=form)
    P = _parameters(m)
    L, theta0 = P["L"], P["theta0"]
    s1 = m.body("slider1", mass=P["m1"], inertia=0, x0=L * sp.sin(theta0), y0=0,
                coordinates=("x1", "y1", "phi1"))
    s2 = m.body("slider2", mass=P["m2"], inertia=0, x0=0, y0=L * sp.cos(theta0),
                coordinates=("x2", "y2", "phi2"))
    # rod axis from slider 2 (top) to slider 1 (bottom): phi = theta - pi/2
    rod = m.body("rod", mass=P["mb"], inertia=P["mb"] * L**2 / 12, x0=L / 2 * sp.sin(theta0),
                 y0=L / 2 * sp.cos(theta0), phi0=theta0 - PI / 2, coordinates=("xb", "yb", "phib"))
    m.fix_coordinate(s1, "y")
    m.fix_coordinate(s1, "phi")
    m.fix_coordinate(s2, "x")
    m.fix_coordinate(s2, "phi")
    m.revolute(rod, (L / 2, 0), s1, (0, 0), name="rod_slider1")
    m.revolute(rod, (-L / 2, 0), s2, (0, 0), name="rod_slider2")
    m.set_independent_coordinates("phib")
    m.gravity(P["g"])
    x1, dx1 = s1.symbols[0], s1.velocities[0]
    m.add_force(-P["k"] * (x1 - L * sp.sin(theta0)) - P["c"] * dx1, x1)
    theta, dtheta = rod.phi + PI / 2, rod.velocities[2]
    apply_torque = lambda u: m.torque(rod, u)  # noqa: E731
    return m, P, dict(theta=theta, dtheta=dtheta, x1=x1, v1=dx1,
                      energy=m.kinetic_energy() + m.potential_energy(), apply_torque=apply_torque)


def _close_loop(m, P, kin, controller):
    """Controller, outputs and the tracking cost, the same for every variant."""
    t = m.time
    thetad = quintic_blend(t, 0, P["tf"], P["theta0"], P["thetaf"], model=m)
    dthetad = sp.diff(thetad, t)
    e, de = kin["theta"] - thetad, kin["dtheta"] - dthetad
    if controller == "pd":
        Kp = m.design_variable("Kp", 100.0, (0.0, 500.0), unit="N.m/rad", description="proportional gain")
        Kd = m.design_variable("Kd", 10.0, (0.0, 500.0), unit="N.m.s/rad", description="derivative gain")
        u = -m.add_controller(PDController("pd", kp=Kp, kd=Kd, error=e, error_rate=de)).output
    else:
        a1 = m.design_variable("a1", 2500.0, (1.0, 1e5), unit="s-2", description="controller Ac[1,0] = -a1")
        a2 = m.design_variable("a2", 70.0, (1.0, 1e3), unit="s-1", description="controller Ac[1,1] = -a2")
        c1 = m.design_variable("c1", 0.0, (-1e5, 1e5), unit="N.m/(rad.s2)", description="controller Cc[0]")
        c2 = m.design_variable("c2", 25000.0, (0.0, 1e6), unit="N.m/(rad.s)", description="controller Cc[1]")
        d = m.design_variable("d", 100.0, (0.0, 500.0), unit="N.m/rad", description="controller Dc")
        u = -m.add_controller(StateSpaceController.controllable_canonical(
            "xc", input=e, denominator=[a1, a2], numerator=[c1, c2], feedthrough=d,
            state_nominals=[1e-5, 1e-3])).output
    kin["apply_torque"](u)
    L = P["L"]
    v1, v1d = kin["v1"], L * sp.cos(thetad) * dthetad
    if m.formulation == "multibody":
        m.output("theta", kin["theta"], unit="rad", description="rod angle from the vertical")
        m.output("dtheta", kin["dtheta"], unit="rad/s", description="rod angular velocity")
    else:
        m.output("x1", kin["x1"], unit="m", description="position of slider 1")
    m.output("v1", v1, unit="m/s", description="velocity of slider 1")
    m.output("v1d", v1d, unit="m/s", description="desired velocity of slider 1")
    m.output("thetad", thetad, unit="rad", description="reference rod angle")
    m.output("u", u, unit="N.m", description="controller torque on the rod")
    m.output("energy", kin["energy"], unit="J",
             description="mechanical energy T + V (spring energy not included)")
    m.cost("J", (v1 - v1d)**2, unit="m2/s",
           description="tracking cost: integral of (v1 - v1d)^2", nominal=0.01)
    return m


def lagrange_pd():
    """Lagrangian form, PD controller u = -(Kp e + Kd de)."""
    return _close_loop(*_lagrange("double_slider_lagrange_pd",
                                  DESCRIPTION + ", Lagrangian form, PD controller"), "pd")


def lagrange_generic():
    """Lagrangian form, 2nd-order controller (c2 s + c1)/(s^2 + a2 s + a1) + d."""
    return _close_loop(*_lagrange("double_slider_lagrange_generic",
                                  DESCRIPTION + ", Lagrangian form, generic 2nd-order controller"),
                       "generic")


def multibody_pd():
    """Multibody constrained form (thesis 5.2.2), PD controller."""
    return _close_loop(*_multibody("double_slider_multibody_pd",
                                   DESCRIPTION + ", multibody constrained form, PD controller"), "pd")


def multibody_generic():
    """Multibody constrained form (thesis 5.2.3), generic 2nd-order controller."""
    return _close_loop(*_multibody("double_slider_multibody_generic",
                                   DESCRIPTION + ", multibody constrained form, generic controller"),
                       "generic")


def multibody_minimal_pd():
    """Minimal-coordinate multibody form (coordinate partitioning), PD controller."""
    m, P, kin = _multibody("double_slider_multibody_minimal_pd",
                           DESCRIPTION + ", multibody minimal-coordinate form, PD controller",
                           form="minimal")
    return _close_loop(m, P, kin, "pd")


VARIANTS = {
    "lagrange-pd": Variant(lagrange_pd, """Lagrangian form: one coordinate, the rod angle
        theta from the vertical; a PD controller u = -(Kp e + Kd de) on the rod makes theta
        track the quintic reference thetad. Design variables L, k, c, Kp, Kd."""),
    "lagrange-generic": Variant(lagrange_generic, """Lagrangian form with the generic
        second-order controller (c2 s + c1)/(s^2 + a2 s + a1) + d in controllable canonical
        form (states xc1, xc2) instead of the PD. Design variables L, k, c, a1, a2, c1, c2,
        d."""),
    "multibody-pd": Variant(multibody_pd, """Multibody constrained form (thesis 5.2.2): the
        sliders and the rod as three bodies in maximal coordinates joined by two pins, the
        index-1 KKT system with Baumgarte stabilisation; PD controller. Design variables L, k,
        c, Kp, Kd; it agrees with lagrange-pd to the integration tolerance."""),
    "multibody-generic": Variant(multibody_generic, """Multibody constrained form (thesis
        5.2.3) with the generic second-order controller of lagrange-generic. Design variables
        L, k, c, a1, a2, c1, c2, d."""),
    "multibody-minimal-pd": Variant(multibody_minimal_pd, """Multibody form in minimal
        coordinates: only the rod angle phib (its rate and the cost) is integrated, the
        sliders' coordinates follow from the constraints at every evaluation; PD controller.
        Design variables L, k, c, Kp, Kd."""),
}
