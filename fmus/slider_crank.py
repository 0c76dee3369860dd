"""Slider-crank: a second mechanism built only from the joint library.

A crank (uniform rod, length r) is pinned to the ground at the origin; a
connecting rod (length l) joins the crank tip to a slider that moves along
the ground's x axis through a translational joint.  Gravity acts in -y.

Specification: docs/models/slider_crank.md.  The crank starts at theta0 with
the rate omega0 (default 0); the other velocities follow from the joints.

Variants: VARIANTS at the end, each with its description.  Design variables:
r and l (both move the initial pose) in every variant, and the gains Kp and
Kd in ``pd``.
"""
import sympy as sp

from codesign.generator import MultibodyModel, PDController, Variant

PI = sp.pi.evalf(17)


def _mechanism(name, description, *, stop_time=2.0, form="maximal"):
    m = MultibodyModel(name, description, stop_time=stop_time, tolerance=1e-8, form=form)
    mc = m.parameter("m_crank", 1.0, unit="kg", positive=True, description="crank mass")
    mr = m.parameter("m_rod", 2.0, unit="kg", positive=True, description="connecting rod mass")
    ms = m.parameter("m_slider", 3.0, unit="kg", positive=True, description="slider mass")
    g = m.parameter("g", 9.81, unit="m/s2", description="gravity in -y")
    th0 = m.parameter("theta0", PI / 3, unit="rad", display_unit="deg",
                      description="initial crank angle")
    om0 = m.parameter("omega0", 0.0, unit="rad/s", description="initial crank rate")
    r = m.design_variable("r", 0.2, (0.05, 0.5), unit="m", positive=True, description="crank length")
    l = m.design_variable("l", 0.6, (0.3, 1.5), unit="m", positive=True,
                          description="connecting rod length")
    # exact initial pose from the geometry, so the assembly starts consistent
    beta0 = sp.asin(-r * sp.sin(th0) / l)
    ax, ay = r * sp.cos(th0), r * sp.sin(th0)
    # the crank's rate is given; the rod's and the slider's follow from the joints
    crank = m.body("crank", mass=mc, inertia=mc * r**2 / 12, x0=ax / 2, y0=ay / 2, phi0=th0,
                   coordinates=("x_crank", "y_crank", "phi_crank"),
                   initial_velocity=(None, None, om0))
    rod = m.body("rod", mass=mr, inertia=mr * l**2 / 12, x0=ax + l / 2 * sp.cos(beta0),
                 y0=ay + l / 2 * sp.sin(beta0), phi0=beta0,
                 coordinates=("x_rod", "y_rod", "phi_rod"))
    slider = m.body("slider", mass=ms, inertia=ms * 0.01, x0=ax + l * sp.cos(beta0), y0=0,
                    coordinates=("x_slider", "y_slider", "phi_slider"))
    m.revolute(m.ground, (0, 0), crank, (-r / 2, 0), name="O")
    m.revolute(crank, (r / 2, 0), rod, (-l / 2, 0), name="A")
    m.revolute(rod, (l / 2, 0), slider, (0, 0), name="B")
    m.translational(m.ground, slider, axis=(1, 0), name="slide")
    m.gravity(g)
    m.output("energy", m.kinetic_energy() + m.potential_energy(), unit="J",
             description="kinetic + potential energy")
    return m, dict(crank=crank, rod=rod, slider=slider, theta0=th0)


def conservative():
    """No friction, no control: the mechanism swings under gravity, energy conserved."""
    m, _ = _mechanism("slider_crank_conservative", "Slider-crank, conservative")
    return m


def pd():
    """PD torque on the crank towards theta0 + 0.5 rad, damper on the slider."""
    m, b = _mechanism("slider_crank_pd", "Slider-crank with a PD-controlled crank")
    Kp = m.design_variable("Kp", 50.0, (0.0, 500.0), unit="N.m/rad", description="proportional gain")
    Kd = m.design_variable("Kd", 5.0, (0.0, 100.0), unit="N.m.s/rad", description="derivative gain")
    c = m.parameter("c", 2.0, unit="N.s/m", nonnegative=True, description="slider damper")
    crank, slider = b["crank"], b["slider"]
    target = b["theta0"] + 0.5
    ctrl = m.add_controller(PDController("pd", kp=Kp, kd=Kd, error=crank.phi - target,
                                         error_rate=crank.velocities[2]))
    u = -ctrl.output
    m.torque(crank, u)
    m.add_force(-c * slider.velocities[0], slider.symbols[0])
    m.output("u", u, unit="N.m", description="crank torque")
    m.cost("J", (crank.phi - target)**2, unit="rad2.s", description="integral of squared angle error",
           nominal=0.1)
    return m


def conservative_minimal():
    """The conservative slider-crank in minimal coordinates (chosen by full pivoting)."""
    m, _ = _mechanism("slider_crank_conservative_minimal", "Slider-crank, conservative, "
                      "minimal coordinates", form="minimal")
    return m


VARIANTS = {
    "conservative": Variant(conservative, """Maximal coordinates, no friction and no
        control: the mechanism swings under gravity from the crank angle theta0 (with the
        crank rate omega0), and its energy is conserved. Design variables r, l."""),
    "pd": Variant(pd, """Maximal coordinates; a PD torque on the crank drives it towards
        theta0 + 0.5 rad, a viscous damper acts on the slider, and the cost J integrates the
        squared angle error. Design variables r, l, Kp, Kd."""),
    "conservative-minimal": Variant(conservative_minimal, """The conservative slider-crank in
        minimal coordinates: the independent coordinate is chosen by full pivoting of Phi_q
        at the initial pose (phi_crank), the other eight follow from the constraints at every
        evaluation. Design variables r, l."""),
}
