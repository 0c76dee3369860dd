"""Chain of N links: the scaling benchmark (docs/models/chain.md).

N identical uniform rods hang from a revolute joint on the ground, each
pinned to the end of the previous one; gravity in -y; a viscous damper on the
relative angle at every joint.  At t = 0 all links lie along +x at rest, so
the initial positions depend on the lengths (the design variables).

Variants ``n2``, ``n4``, ``n8``, ``n16`` (multibody maximal form).
"""
import sympy as sp

from codesign.generator import MultibodyModel, Variant


def chain(n):
    m = MultibodyModel(f"chain_{n}", f"Chain of {n} links hanging from a revolute joint",
                       stop_time=5.0, tolerance=1e-8)
    mass = m.parameter("m", 1.0, unit="kg", positive=True, description="mass of every link")
    g = m.parameter("g", 9.81, unit="m/s2", description="gravity in -y")
    c = m.parameter("c", 0.1, unit="N.m.s/rad", nonnegative=True,
                    description="viscous damper on every relative joint angle")
    lengths = [m.design_variable(f"l{i}", 1.0, (0.5, 2.0), unit="m", positive=True,
                                 description=f"length of link {i}") for i in range(1, n + 1)]
    links = []
    x_start = sp.Integer(0)
    for i, l in enumerate(lengths, start=1):
        links.append(m.body(f"link{i}", mass=mass, inertia=mass * l**2 / 12, x0=x_start + l / 2,
                            y0=0, phi0=0, coordinates=(f"x{i}", f"y{i}", f"phi{i}"),
                            nominals=(n, n, 1.0), velocity_nominals=(n, n, 1.0)))
        x_start = x_start + l
    m.revolute(m.ground, (0, 0), links[0], (-lengths[0] / 2, 0), name="J1")
    for i in range(1, n):
        m.revolute(links[i - 1], (lengths[i - 1] / 2, 0), links[i], (-lengths[i] / 2, 0),
                   name=f"J{i + 1}")
    m.gravity(g)
    # dampers on relative angles: torque -c w_rel on the outer link, +c w_rel on the inner one
    previous_rate = sp.Integer(0)
    for i, link in enumerate(links):
        rate = link.velocities[2]
        tau = -c * (rate - previous_rate)
        m.torque(link, tau)
        if i > 0:
            m.torque(links[i - 1], -tau)
        previous_rate = rate
    tip = m.position(links[-1], (lengths[-1] / 2, 0))
    m.output("x_end", tip[0], unit="m", description="x of the chain's free end")
    m.output("y_end", tip[1], unit="m", description="y of the chain's free end")
    m.output("energy", m.kinetic_energy() + m.potential_energy(), unit="J",
             description="mechanical energy; only falls, by the damper work")
    return m


VARIANTS = {f"n{n}": Variant(lambda n=n: chain(n), f"""A chain of {n} links hanging from a
    revolute joint, with a viscous damper at every joint, in maximal coordinates ({3 * n}
    coordinates, {2 * n} constraint rows), released at rest along +x. Design variables: the
    link lengths l1 to l{n}.""")
            for n in (2, 4, 8, 16)}
