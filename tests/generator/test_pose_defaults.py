"""A spring's default free length and the assembled pose (issue 29 item 4).

The FMU starts from the pose its initial assembly finds, so a free length
taken from a declared pose that is not assembled is a silent preload.  The
four-bar's geometry (fmus/four_bar.py) with its spring left at the default:
with the declared pose consistent the default is the distance at the
assembled pose, computed here by hand; with a declared pose that is only
nearly consistent, or consistent at the nominal design only, the model is
refused, and the message reports the assembled length computed here.
"""
import math

import pytest
import sympy as sp

from codesign.fmus.four_bar import loop_closure
from codesign.generator import ModelDefinitionError, MultibodyModel
from codesign.generator.closed_loop import build_system

NOMINAL = dict(L_ground=0.35, L_crank=0.1, L_coupler=0.35, L_rocker=0.3, theta0=0.3,
               x_anchor=0.55, y_anchor=0.3)


def rocker_tip_by_hand(L_ground, L_crank, L_coupler, L_rocker, theta0, **_):
    """B: the intersection above the ground line of the circle of radius L_coupler
    about the crank's tip A and the circle of radius L_rocker about O4."""
    ax, ay = L_crank * math.cos(theta0), L_crank * math.sin(theta0)
    dx, dy = L_ground - ax, -ay                      # A -> O4
    d = math.hypot(dx, dy)
    along = (L_coupler**2 - L_rocker**2 + d**2) / (2 * d)
    across = math.sqrt(L_coupler**2 - along**2)
    mx, my = ax + along * dx / d, ay + along * dy / d
    candidates = [(mx - across * dy / d, my + across * dx / d),
                  (mx + across * dy / d, my - across * dx / d)]
    return max(candidates, key=lambda b: b[1])


def spring_length_by_hand(values):
    bx, by = rocker_tip_by_hand(**values)
    return math.hypot(bx - values["x_anchor"], by - values["y_anchor"])


def four_bar(rocker_offset=0.0, numeric_pose=False, length0=None):
    """The four-bar of fmus/four_bar.py (crank held by set_independent_coordinates),
    its spring's free length left to the default unless `length0`; the declared
    rocker (and coupler) angles off by `rocker_offset`; with `numeric_pose` the pose
    is numbers, right at the nominal coupler length only."""
    m = MultibodyModel("four_bar_test", stop_time=1.0)
    P = {name: m.parameter(name, value) for name, value in NOMINAL.items()
         if name != "L_coupler"}
    P["L_coupler"] = m.design_variable("L_coupler", NOMINAL["L_coupler"], (0.3, 0.42))
    phi3, phi4, (ax, ay), (bx, by) = loop_closure(P["theta0"], P["L_ground"], P["L_crank"],
                                                  P["L_coupler"], P["L_rocker"])
    phi3, phi4 = phi3 + rocker_offset, phi4 + rocker_offset
    L_rocker, L_ground = P["L_rocker"], P["L_ground"]
    poses = {"crank": (P["L_crank"], (ax / 2, ay / 2), P["theta0"]),
             "coupler": (P["L_coupler"], ((ax + bx) / 2, (ay + by) / 2), phi3),
             "rocker": (L_rocker, (L_ground + L_rocker / 2 * sp.cos(phi4),
                                   L_rocker / 2 * sp.sin(phi4)), phi4)}
    numbers = {P[n]: v for n, v in NOMINAL.items()}
    bars = {}
    for bar, (length, (x0, y0), phi0) in poses.items():
        if numeric_pose:
            x0, y0, phi0 = (float(sp.sympify(e).xreplace(numbers)) for e in (x0, y0, phi0))
        bars[bar] = m.body(bar, mass=length, inertia=length**3 / 12, x0=x0, y0=y0, phi0=phi0,
                           coordinates=(f"x_{bar}", f"y_{bar}", f"theta_{bar}"))
    crank, coupler, rocker = bars["crank"], bars["coupler"], bars["rocker"]
    m.revolute(m.ground, (0, 0), crank, (-P["L_crank"] / 2, 0), name="O2")
    m.revolute(crank, (P["L_crank"] / 2, 0), coupler, (-P["L_coupler"] / 2, 0), name="A")
    m.revolute(coupler, (P["L_coupler"] / 2, 0), rocker, (L_rocker / 2, 0), name="B")
    m.revolute(m.ground, (L_ground, 0), rocker, (-L_rocker / 2, 0), name="O4")
    m.set_independent_coordinates("theta_crank")
    m.spring_damper(rocker, (L_rocker / 2, 0), m.ground, (P["x_anchor"], P["y_anchor"]),
                    k=50, c=1, length0=length0)
    return m


def free_length(model):
    """The free length in the spring's force, at the nominal parameters: the force is
    -k (length - length0) - c dlength/dt, so length0 = length + force / k at rest
    (at any pose: the rocker's tip at (0.3, 0.3), here)."""
    (_, force, _), = [f for f in model.forces if f[0] == "work"]
    rocker = model.bodies["rocker"]
    values = {p.symbol: p.value for p in model.parameters.values()}
    pose = {**{v: 0 for v in rocker.velocities},
            **dict(zip(rocker.symbols, (0.3 - NOMINAL["L_rocker"] / 2, 0.3, 0.0)))}
    tip = rocker.point(sp.Matrix([NOMINAL["L_rocker"] / 2, 0]))
    length = math.hypot(float(tip[0].xreplace(pose)) - NOMINAL["x_anchor"],
                        float(tip[1].xreplace(pose)) - NOMINAL["y_anchor"])
    return length + float(force[0].xreplace({**values, **pose})) / 50


def test_a_consistent_declared_pose_gives_the_assembled_length():
    model = four_bar()
    build_system(model)                                  # accepted
    assert free_length(model) == pytest.approx(spring_length_by_hand(NOMINAL), rel=1e-12)


def test_a_nearly_consistent_declared_pose_is_refused_with_the_assembled_length():
    """Before: accepted, with the declared pose's length as the free length (a preload)."""
    model = four_bar(rocker_offset=0.02)
    with pytest.raises(ModelDefinitionError) as error:
        build_system(model)
    message = str(error.value)
    assert message.startswith("spring_damper 1 (between 'rocker' and 'ground'): its free length "
                              "defaults to its length at the initial pose, but the declared pose "
                              "is not the assembled one at the nominal parameters")
    assembled = float(message.split(" m at the assembled one")[0].rsplit(" and ", 1)[1])
    assert assembled == pytest.approx(spring_length_by_hand(NOMINAL), rel=1e-9)
    declared = float(message.split(" m at the declared pose")[0].rsplit(" is ", 1)[1])
    assert abs(declared - assembled) > 1e-3
    assert message.endswith("declare initial poses that satisfy the joints, or give length0")


def test_a_pose_right_at_the_nominal_design_only_is_refused_at_a_bound():
    model = four_bar(numeric_pose=True)
    with pytest.raises(ModelDefinitionError, match="not the assembled one at L_coupler = 0.3 "
                                                   r"\(its lower bound\)") as error:
        build_system(model)
    assembled = float(str(error.value).split(" m at the assembled one")[0].rsplit(" and ", 1)[1])
    assert assembled == pytest.approx(spring_length_by_hand({**NOMINAL, "L_coupler": 0.3}),
                                      rel=1e-9)


def test_a_given_free_length_needs_no_consistent_pose():
    model = four_bar(rocker_offset=0.02, length0=0.25)
    build_system(model)
    assert free_length(model) == pytest.approx(0.25, rel=1e-12)
