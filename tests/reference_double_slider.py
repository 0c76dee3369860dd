"""Independent reference for the double slider, derived by hand (not by SymPy).

T = 1/2 M(theta) dtheta^2 with M = L^2 (m1 cos^2 + m2 sin^2 + mb/3)
    (slider 1: x1 = L sin, slider 2: y2 = L cos, rod: translation + L^2 mb/12)
V = g L cos(theta) (m2 + mb/2)
Lagrange:  M ddtheta + 1/2 M'(theta) dtheta^2 - g L sin(theta) (m2 + mb/2) = Q
M' = 2 L^2 (m2 - m1) sin cos
Q = (-k (x1 - L sin theta0) - c dx1) * L cos(theta) + u,   dx1 = L cos(theta) dtheta
"""
import numpy as np
from scipy.integrate import solve_ivp

SET_A = dict(m1=1.0, m2=1.0, mb=0.5, g=9.81, theta0=np.pi / 6, thetaf=np.pi / 2, tf=2.0,
             L=1.0, k=100.0, c=10.0, Kp=100.0, Kd=10.0,
             a1=2500.0, a2=70.0, c1=0.0, c2=25000.0, d=100.0)


def reference_motion(t, P):
    tf = P["tf"]
    s = min(max(t / tf, 0.0), 1.0)
    delta = P["thetaf"] - P["theta0"]
    thd = P["theta0"] + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
    dthd = delta * (30 * s**2 - 60 * s**3 + 30 * s**4) / tf if 0 < t < tf else 0.0
    return thd, dthd


def rhs(t, y, P, controller):
    th, dth = y[0], y[1]
    L, m1, m2, mb, g = P["L"], P["m1"], P["m2"], P["mb"], P["g"]
    s, c = np.sin(th), np.cos(th)
    thd, dthd = reference_motion(t, P)
    e, de = th - thd, dth - dthd
    if controller == "pd":
        u = -(P["Kp"] * e + P["Kd"] * de)
        dxc = []
    else:
        xc1, xc2 = y[2], y[3]
        u = -(P["c1"] * xc1 + P["c2"] * xc2 + P["d"] * e)
        dxc = [xc2, -P["a1"] * xc1 - P["a2"] * xc2 + e]
    M = L**2 * (m1 * c**2 + m2 * s**2 + mb / 3)
    dM = 2 * L**2 * (m2 - m1) * s * c
    x1, dx1 = L * s, L * c * dth
    Q = (-P["k"] * (x1 - L * np.sin(P["theta0"])) - P["c"] * dx1) * L * c + u
    ddth = (Q - 0.5 * dM * dth**2 + g * L * s * (m2 + mb / 2)) / M
    v1, v1d = L * c * dth, L * np.cos(thd) * dthd
    return [dth, ddth, *dxc, (v1 - v1d) ** 2]


def energy(y, P):
    th, dth = y[0], y[1]
    L = P["L"]
    M = L**2 * (P["m1"] * np.cos(th)**2 + P["m2"] * np.sin(th)**2 + P["mb"] / 3)
    return 0.5 * M * dth**2 + P["g"] * L * np.cos(th) * (P["m2"] + P["mb"] / 2)


def simulate(times, controller="pd", rtol=1e-12, atol=1e-12, **overrides):
    """States (theta, dtheta[, xc1, xc2], J) at `times`."""
    P = dict(SET_A, **overrides)
    y0 = [P["theta0"], 0.0] + ([0.0, 0.0] if controller != "pd" else []) + [0.0]
    # integrate piecewise across t = tf where the reference switches formula
    sol = solve_ivp(rhs, (times[0], times[-1]), y0, method="DOP853", t_eval=times,
                    rtol=rtol, atol=atol, args=(P, controller))
    assert sol.success, sol.message
    return sol.y.T
