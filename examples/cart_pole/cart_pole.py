"""Cart-pole: a uniform pole of length l on a cart, balanced upright by a
state-feedback force on the cart, from a tilt of 0.1 rad.

The structure (the pole's length l) and the controller (four gains) are
designed together: a longer pole falls more slowly but is heavier to hold.
"""
import sympy as sp

from codesign.generator import LagrangianModel


def cart_pole():
    """Lagrangian form, state feedback u = kx x + kdx dx + kth th + kdth dth; the pole's
    length l and the four gains are the design variables."""
    m = LagrangianModel("cart_pole", "Cart-pole balanced by state feedback", tolerance=1e-8)
    M = m.parameter("M", 1.0, unit="kg", positive=True, description="mass of the cart")
    mp = m.parameter("mp", 0.2, unit="kg", positive=True, description="mass of the pole")
    g = m.parameter("g", 9.81, unit="m/s2", description="gravity")
    th0 = m.parameter("th0", 0.1, unit="rad", description="initial tilt of the pole")
    tf = m.parameter("tf", 5.0, unit="s", positive=True, description="end of the run")
    m.stop_time = tf
    l = m.design_variable("l", 0.6, (0.3, 1.2), unit="m", positive=True,
                          description="length of the pole")
    kx = m.design_variable("kx", 1.0, (0.0, 20.0), unit="N/m", description="position gain")
    kdx = m.design_variable("kdx", 2.0, (0.0, 30.0), unit="N.s/m", description="velocity gain")
    kth = m.design_variable("kth", 25.0, (10.0, 150.0), unit="N/rad", description="tilt gain")
    kdth = m.design_variable("kdth", 4.0, (0.0, 40.0), unit="N.s/rad",
                             description="tilt-rate gain")

    x, dx = m.coordinate("x", unit="m", description="position of the cart")
    th, dth = m.coordinate("th", initial=th0, unit="rad", description="tilt from upright")
    xp, yp = x + l / 2 * sp.sin(th), l / 2 * sp.cos(th)      # the pole's centre of mass
    v = m.velocity_of
    m.set_kinetic_energy((M * dx**2 + mp * (v(xp)**2 + v(yp)**2)
                          + mp * l**2 / 12 * dth**2) / 2)
    m.set_potential_energy(mp * g * yp)
    u = kx * x + kdx * dx + kth * th + kdth * dth
    m.add_generalized_force(x, u)

    # the drawing: the cart on its track, the pole from the cart's centre to its tip
    m.draw_point("cart", (x, 0))
    m.draw_point("tip", (x + l * sp.sin(th), l * sp.cos(th)))
    m.draw_block("cart", "cart", width=0.3, height=0.15)
    m.draw_rod("pole", "cart", "tip", width=0.03)
    m.draw_circle("pivot", "cart", radius=0.02)
    m.draw_ground((-1.0, -0.075), (1.0, -0.075))
    m.draw_path("tip", "tip of the pole")

    m.output("u", u, unit="N", description="force on the cart")
    m.cost("J", x**2 + 10 * th**2 + 0.01 * u**2, description="regulation cost", nominal=0.1)
    return m


VARIANTS = {"state-feedback": cart_pole}


def upright_screen(design, M=1.0, mp=0.2, g=9.81, decay=0.1):
    """A study's screen: None when the loop linearised about the upright pole
    decays faster than exp(-decay t), else why not (the design is then not
    simulated: an unstable one would fall over and tumble)."""
    import numpy as np
    l = design["l"]
    mass = np.array([[M + mp, mp * l / 2], [mp * l / 2, mp * l**2 / 3]])
    stiffness = np.array([[design["kx"], design["kth"]], [0.0, mp * g * l / 2]])
    damping = np.array([[design["kdx"], design["kdth"]], [0.0, 0.0]])
    inv = np.linalg.inv(mass)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [inv @ stiffness, inv @ damping]])
    rate = float(np.max(np.linalg.eigvals(A).real))
    return None if rate < -decay else f"the upright loop decays too slowly (rate {rate:.3g} 1/s)"
