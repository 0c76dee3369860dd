"""Four-bar: a crank-rocker linkage whose crank a PD torque turns once round.

Specification: docs/models/four_bar.md.  Ground pivots O2 at the origin and
O4 at (L_ground, 0); the crank (O2 to A), the coupler (A to B) and the
rocker (O4 to B) are uniform bars of linear density rho, joined by four
revolute joints.  With the nominal lengths (0.35, 0.1, 0.35, 0.3 m) the
linkage is a Grashof crank-rocker: the crank turns fully, the rocker swings
between 93 and 136 degrees.  A PD torque on the crank tracks one revolution,
a quintic from theta0 to theta0 + 2 pi over [0, t_move]; a spring-damper
pulls the rocker's tip B towards a ground anchor.  Gravity acts in -y.

The initial pose is the loop closure at theta0 in closed form (the open
branch, B above the ground line), for any lengths, so that the assembly
starts consistent and the spring's free length is its length at that pose.

Variants: VARIANTS at the end.  Design variables: the gains Kp and Kd, the
spring's k and c, and the coupler length L_coupler.
"""
import sympy as sp

from codesign.generator import MultibodyModel, PDController, Variant, quintic_blend

DESCRIPTION = "Four-bar crank-rocker with a PD-controlled crank and a spring-damper on the rocker"
PI = sp.pi.evalf(17)


def loop_closure(crank_angle, L_ground, L_crank, L_coupler, L_rocker):
    """The coupler and rocker angles at a crank angle, open branch (B above O2 O4).

    Law of cosines in the triangle A B O4: with D = A - O4, the rocker makes
    the angle gamma with D at O4, turned towards +y.

    Parameters
    ----------
    crank_angle : expression
        The crank's angle from the x axis, in rad.
    L_ground, L_crank, L_coupler, L_rocker : expression
        The link lengths, in m.

    Returns
    -------
    tuple of sympy.Expr
        (coupler angle, rocker angle), in rad, and the points A and B as
        (x, y) tuples: ``(phi_coupler, phi_rocker, A, B)``.
    """
    ax, ay = L_crank * sp.cos(crank_angle), L_crank * sp.sin(crank_angle)
    # beta: the angle of O4 -> A measured from -x; continuous over a turn since L_crank < L_ground
    beta = sp.atan2(ay, L_ground - ax)
    f2 = (L_ground - ax)**2 + ay**2
    gamma = sp.acos((L_rocker**2 + f2 - L_coupler**2) / (2 * L_rocker * sp.sqrt(f2)))
    phi_rocker = PI - beta - gamma
    bx, by = L_ground + L_rocker * sp.cos(phi_rocker), L_rocker * sp.sin(phi_rocker)
    phi_coupler = sp.atan2(by - ay, bx - ax)
    return phi_coupler, phi_rocker, (ax, ay), (bx, by)


def _four_bar(name, description, form="maximal"):
    m = MultibodyModel(name, description, stop_time=2.0, tolerance=1e-8, form=form)
    rho = m.parameter("rho", 2.0, unit="kg/m", positive=True,
                      description="linear density of the bars")
    g = m.parameter("g", 9.81, unit="m/s2", description="gravity in -y")
    L_ground = m.parameter("L_ground", 0.35, unit="m", positive=True,
                           description="ground link O2 O4")
    L_crank = m.parameter("L_crank", 0.1, unit="m", positive=True, description="crank O2 A")
    L_rocker = m.parameter("L_rocker", 0.3, unit="m", positive=True, description="rocker O4 B")
    theta0 = m.parameter("theta0", 0.0, unit="rad", display_unit="deg",
                         description="initial crank angle from the x axis")
    t_move = m.parameter("t_move", 1.0, unit="s", positive=True,
                         description="duration of the crank's revolution")
    x_anchor = m.parameter("x_anchor", 0.55, unit="m",
                           description="x of the spring's ground anchor")
    y_anchor = m.parameter("y_anchor", 0.3, unit="m", description="y of the spring's ground anchor")
    # the bounds keep the crank-rocker: |L_coupler - L_rocker| <= 0.25 m and
    # L_coupler + L_rocker >= 0.45 m, the extremes of |A O4|, with a transmission
    # angle between 36 and 97 degrees
    L_coupler = m.design_variable("L_coupler", 0.35, (0.3, 0.42), unit="m", positive=True,
                                  description="coupler A B")
    Kp = m.design_variable("Kp", 20.0, (1.0, 100.0), unit="N.m/rad",
                           description="proportional gain on the crank angle")
    Kd = m.design_variable("Kd", 1.0, (0.05, 5.0), unit="N.m.s/rad",
                           description="derivative gain on the crank rate")
    k = m.design_variable("k", 50.0, (0.0, 500.0), unit="N/m",
                          description="spring stiffness, rocker tip to the anchor")
    c = m.design_variable("c", 1.0, (0.0, 20.0), unit="N.s/m",
                          description="damper coefficient, rocker tip to the anchor")

    phi3, phi4, (ax, ay), (bx, by) = loop_closure(theta0, L_ground, L_crank, L_coupler, L_rocker)
    bars = {}
    for bar, length, (x0, y0), phi0 in (
            ("crank", L_crank, (ax / 2, ay / 2), theta0),
            ("coupler", L_coupler, ((ax + bx) / 2, (ay + by) / 2), phi3),
            ("rocker", L_rocker, (L_ground + L_rocker / 2 * sp.cos(phi4),
                                  L_rocker / 2 * sp.sin(phi4)), phi4)):
        mass = rho * length
        bars[bar] = m.body(bar, mass=mass, inertia=mass * length**2 / 12, x0=x0, y0=y0,
                           phi0=phi0, coordinates=(f"x_{bar}", f"y_{bar}", f"theta_{bar}"),
                           nominals=(0.1, 0.1, 1.0), velocity_nominals=(1.0, 1.0, 10.0))
    crank, coupler, rocker = bars["crank"], bars["coupler"], bars["rocker"]
    m.revolute(m.ground, (0, 0), crank, (-L_crank / 2, 0), name="O2")
    m.revolute(crank, (L_crank / 2, 0), coupler, (-L_coupler / 2, 0), name="A")
    m.revolute(coupler, (L_coupler / 2, 0), rocker, (L_rocker / 2, 0), name="B")
    m.revolute(m.ground, (L_ground, 0), rocker, (-L_rocker / 2, 0), name="O4")
    m.set_independent_coordinates("theta_crank")
    m.gravity(g)

    # the spring-damper from the rocker's tip B to the anchor, free at the initial pose
    free_length = sp.sqrt((bx - x_anchor)**2 + (by - y_anchor)**2)
    m.spring_damper(rocker, (L_rocker / 2, 0), m.ground, (x_anchor, y_anchor), k=k, c=c,
                    length0=free_length)
    tip = m.position(rocker, (L_rocker / 2, 0))
    length = sp.sqrt((tip[0] - x_anchor)**2 + (tip[1] - y_anchor)**2)

    # one revolution, rest to rest; its ends are the model's non-smooth times
    t = m.time
    theta_ref = quintic_blend(t, 0, t_move, theta0, theta0 + 2 * PI, model=m)
    theta, dtheta = crank.phi, crank.velocities[2]
    pd = m.add_controller(PDController("pd", kp=Kp, kd=Kd, error=theta - theta_ref,
                                       error_rate=dtheta - sp.diff(theta_ref, t)))
    u = -pd.output
    m.torque(crank, u)

    m.output("theta_ref", theta_ref, unit="rad", description="reference crank angle")
    m.output("u", u, unit="N.m", description="controller torque on the crank")
    m.output("x_tip", tip[0], unit="m", description="x of the rocker's tip B")
    m.output("y_tip", tip[1], unit="m", description="y of the rocker's tip B")
    m.output("spring_force", k * (length - free_length) + c * m.velocity_of(length), unit="N",
             description="tension of the spring-damper (> 0 pulls the tip to the anchor)")
    m.output("energy", m.kinetic_energy() + m.potential_energy()
             + k * (length - free_length)**2 / 2, unit="J",
             description="kinetic + gravity + spring energy")
    m.cost("J", (theta - theta_ref)**2, unit="rad2.s", nominal=1e-3,
           description="tracking cost: integral of (theta_crank - theta_ref)^2")
    return m


def pd():
    """Maximal coordinates: three bars, four pins, Baumgarte-stabilised KKT form."""
    return _four_bar("four_bar_pd", DESCRIPTION + ", maximal coordinates")


def pd_minimal():
    """Minimal coordinates: only the crank angle (its rate and J) is integrated."""
    return _four_bar("four_bar_pd_minimal", DESCRIPTION + ", minimal coordinates", form="minimal")


VARIANTS = {
    "pd": Variant(pd, """Maximal coordinates: the crank, the coupler and the rocker as three
        bodies joined by four pins (index-1 KKT form with Baumgarte stabilisation); a PD
        torque on the crank tracks one revolution in t_move, a spring-damper pulls the
        rocker's tip to a ground anchor. Design variables L_coupler, Kp, Kd, k, c."""),
    "pd-minimal": Variant(pd_minimal, """The same linkage in minimal coordinates: only the
        crank angle theta_crank, its rate and J are integrated, the coupler's and the
        rocker's coordinates follow from the loop closure at every evaluation. Design
        variables L_coupler, Kp, Kd, k, c."""),
}
