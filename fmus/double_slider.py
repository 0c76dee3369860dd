"""Double slider: the thesis's proof-of-concept mechanism (chapter 5).

Specification: shared/models/double_slider.md (set A).  A uniform rod of
length L joins slider 1 (horizontal, spring k and damper c to the wall) and
slider 2 (vertical).  theta is measured from the vertical; a controller
applies the torque u to the rod to track a quintic reference thetad(t).

Variants (``generate-fmu fmus/double_slider.py --list-variants``):

- ``lagrange-pd``       Lagrangian form, PD controller (design: L, k, c, Kp, Kd)
- ``lagrange-generic``  Lagrangian form, 2nd-order state-space controller
                        (design: L, k, c, a1, a2, c1, c2, d)
"""
import sympy as sp

from generator import LagrangianModel, PDController, StateSpaceController, quintic_blend

DESCRIPTION = "Double slider (rod between a horizontal and a vertical slider), set A"


def _common(name, description):
    """Parameters, kinematics, energies and forces shared by all variants."""
    m = LagrangianModel(name, description, stop_time=None, tolerance=1e-8)
    t = m.time
    m1 = m.parameter("m1", 1.0, unit="kg", description="mass of the horizontal slider", positive=True)
    m2 = m.parameter("m2", 1.0, unit="kg", description="mass of the vertical slider", positive=True)
    mb = m.parameter("mb", 0.5, unit="kg", description="mass of the uniform rod", positive=True)
    g = m.parameter("g", 9.81, unit="m/s2", description="gravity, acting in -y")
    theta0 = m.parameter("theta0", sp.pi.evalf(17) / 6, unit="rad", display_unit="deg",
                         description="initial rod angle from the vertical")
    thetaf = m.parameter("thetaf", sp.pi.evalf(17) / 2, unit="rad", display_unit="deg",
                         description="final angle of the reference motion")
    tf = m.parameter("tf", 2.0, unit="s", positive=True,
                     description="end of the reference motion and of the simulation")
    m.stop_time = tf
    L = m.design_variable("L", 1.0, (0.25, 2.5), unit="m", positive=True,
                          description="rod length")
    k = m.design_variable("k", 100.0, (0.0, 500.0), unit="N/m",
                          description="spring stiffness, slider 1 to the wall")
    c = m.design_variable("c", 10.0, (0.0, 500.0), unit="N.s/m",
                          description="damper coefficient, slider 1 to the wall")

    theta, dtheta = m.coordinate("theta", velocity="dtheta", initial=theta0, initial_velocity=0,
                                 unit="rad", description="rod angle from the vertical")

    x1 = L * sp.sin(theta)                    # slider 1 on the horizontal line
    y2 = L * sp.cos(theta)                    # slider 2 on the vertical line
    xb, yb = L / 2 * sp.sin(theta), L / 2 * sp.cos(theta)   # rod centre of mass
    Ib = mb * L**2 / 12
    v = m.velocity_of
    T = (m1 * v(x1)**2 + m2 * v(y2)**2 + mb * (v(xb)**2 + v(yb)**2) + Ib * dtheta**2) / 2
    V = g * (m2 * y2 + mb * yb)
    m.set_kinetic_energy(T)
    m.set_potential_energy(V)
    # spring unstretched at the initial configuration, damper on dx1/dt
    m.add_force(-k * (x1 - L * sp.sin(theta0)) - c * v(x1), x1)

    thetad = quintic_blend(t, 0, tf, theta0, thetaf)
    dthetad = sp.diff(thetad, t)
    v1, v1d = L * sp.cos(theta) * dtheta, L * sp.cos(thetad) * dthetad
    kin = dict(m=m, t=t, theta=theta, dtheta=dtheta, thetad=thetad, dthetad=dthetad,
               x1=x1, v1=v1, v1d=v1d, energy=T + V)
    return kin


def _finish(kin, torque):
    """Apply the controller torque, declare the outputs and the cost."""
    m, theta = kin["m"], kin["theta"]
    m.add_generalized_force(theta, torque)
    m.output("x1", kin["x1"], unit="m", description="position of slider 1")
    m.output("v1", kin["v1"], unit="m/s", description="velocity of slider 1")
    m.output("v1d", kin["v1d"], unit="m/s", description="desired velocity of slider 1")
    m.output("thetad", kin["thetad"], unit="rad", description="reference rod angle")
    m.output("u", torque, unit="N.m", description="controller torque on the rod")
    m.output("energy", kin["energy"], unit="J",
             description="mechanical energy T + V (spring energy not included)")
    m.cost("J", (kin["v1"] - kin["v1d"])**2, unit="m2/s",
           description="tracking cost: integral of (v1 - v1d)^2", nominal=0.01)
    return m


def lagrange_pd():
    """Lagrangian form, PD controller u = -(Kp e + Kd de)."""
    kin = _common("double_slider_lagrange_pd", DESCRIPTION + ", Lagrangian form, PD controller")
    m = kin["m"]
    Kp = m.design_variable("Kp", 100.0, (0.0, 500.0), unit="N.m/rad",
                           description="proportional gain")
    Kd = m.design_variable("Kd", 10.0, (0.0, 500.0), unit="N.m.s/rad",
                           description="derivative gain")
    pd = m.add_controller(PDController("pd", kp=Kp, kd=Kd,
                                       error=kin["theta"] - kin["thetad"],
                                       error_rate=kin["dtheta"] - kin["dthetad"]))
    return _finish(kin, -pd.output)


def lagrange_generic():
    """Lagrangian form, 2nd-order controller (c2 s + c1)/(s^2 + a2 s + a1) + d."""
    kin = _common("double_slider_lagrange_generic",
                  DESCRIPTION + ", Lagrangian form, generic 2nd-order controller")
    m = kin["m"]
    a1 = m.design_variable("a1", 2500.0, (1.0, 1e5), unit="s-2", description="controller Ac[1,0] = -a1")
    a2 = m.design_variable("a2", 70.0, (1.0, 1e3), unit="s-1", description="controller Ac[1,1] = -a2")
    c1 = m.design_variable("c1", 0.0, (-1e5, 1e5), unit="N.m/(rad.s2)", description="controller Cc[0]")
    c2 = m.design_variable("c2", 25000.0, (0.0, 1e6), unit="N.m/(rad.s)", description="controller Cc[1]")
    d = m.design_variable("d", 100.0, (0.0, 500.0), unit="N.m/rad", description="controller Dc")
    ctrl = m.add_controller(StateSpaceController.controllable_canonical(
        "xc", input=kin["theta"] - kin["thetad"], denominator=[a1, a2], numerator=[c1, c2],
        feedthrough=d, state_nominals=[1e-5, 1e-3]))
    return _finish(kin, -ctrl.output)


VARIANTS = {
    "lagrange-pd": lagrange_pd,
    "lagrange-generic": lagrange_generic,
}
