"""The figure of ``codesign simulate``: which signals it draws, and the drawing.

By default the panels are the signals a user of the FMU looks at first: the
cost integrals, the outputs the model declares, the inputs, then the
coordinates (not their velocities, nor every sensitivity state), and one panel
of the first cost's sensitivities.  ``--plot`` chooses the panels instead, by
names or glob patterns.  Which states are costs and which are coordinates is
read from the FMU's ModelStructure (the dependencies of the derivatives), so
this works on any FMU that declares them.
"""
from __future__ import annotations

import difflib
import fnmatch
import math
import textwrap
from dataclasses import dataclass

import numpy as np

from .objectives import split_sens

__all__ = ["Panel", "PlotSelectionError", "MAX_PANELS", "default_panels", "chosen_panels",
           "plottable_names", "classify_states", "trajectories_figure"]

# a figure of at most 5 x 3 panels stays readable
MAX_PANELS = 15
# the outputs every multibody model of this generator gets (drift norms and
# Lagrange multipliers, generator/multibody.py): diagnostics, drawn when asked
DIAGNOSTICS = ("constraint_norm", "constraint_velocity_norm", "lambda_*")
# the drawing's point coordinates (generator/visual.py): for `codesign animate`, drawn when asked
DRAWING = "visual.*"
# a title longer than this is wrapped (a panel is 4.2 in wide)
TITLE_WIDTH = 34


class PlotSelectionError(ValueError):
    """A ``--plot`` pattern that matches no variable, or too many panels."""


@dataclass(frozen=True)
class Panel:
    """One panel of the figure.

    Attributes
    ----------
    title : str
        The panel's title (wrapped when drawn).
    signals : tuple of str
        The variables drawn in it.
    normalised : bool
        Each signal is divided by its largest size (the sensitivities' panel).
    """

    title: str
    signals: tuple
    normalised: bool = False


def classify_states(model_description):
    """The FMU's states by role, from the dependencies of their derivatives.

    A coordinate ``q`` has a derivative that depends on one other state only,
    its velocity, and other derivatives depend on ``q``; a cost integral is a
    state no other derivative depends on.  The states are taken in order, a
    velocity found is not a coordinate (this generator lists the coordinates
    first, so an undamped oscillator's two states are not mistaken for each
    other).  Sensitivity states ``d(x)/d(p)`` are left out.

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
        The FMU's model description.

    Returns
    -------
    dict or None
        {"coordinates": [...], "velocities": [...], "costs": [...], "others":
        [...]} in the FMU's order; None if a derivative does not declare its
        dependencies (the roles cannot be told).
    """
    deps = {}
    for unknown in model_description.derivatives:
        state = unknown.variable.derivative.name
        if split_sens(state)[0] is not None:
            continue
        if unknown.dependencies is None:
            return None
        deps[state] = {v.name for v in unknown.dependencies}
    used = {n for state, on in deps.items() for n in on if n != state}
    coordinates, velocities = [], []
    for state, on in deps.items():
        (velocity,) = on if len(on) == 1 else (None,)
        if (velocity in deps and velocity != state and state in used
                and state not in velocities and velocity not in coordinates):
            coordinates.append(state)
            velocities.append(velocity)
    costs = [s for s in deps if s not in used and s not in coordinates + velocities]
    others = [s for s in deps if s not in coordinates + velocities + costs]
    return {"coordinates": coordinates, "velocities": velocities, "costs": costs,
            "others": others}


def plottable_names(model_description):
    """Every variable a panel can show: outputs, inputs and local variables.

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
        The FMU's model description.

    Returns
    -------
    list of str
        In the FMU's order (parameters are constants and are left out).
    """
    return [v.name for v in model_description.modelVariables
            if v.causality in ("output", "input", "local")]


def default_panels(model_description):
    """The panels ``codesign simulate`` draws without ``--plot``.

    In order: the cost integrals, the outputs the model declares (not states,
    sensitivities, ``cs_*`` variables or the multibody diagnostics
    `DIAGNOSTICS`), the inputs, the coordinates, the other states that are not
    velocities; then one panel of the first cost's sensitivities, each over
    its largest size (scaled to 1).  At most `MAX_PANELS`; the rest are counted.  An FMU that
    does not declare its derivatives' dependencies gets its outputs and inputs,
    or its states if it has neither.

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
        The FMU's model description.

    Returns
    -------
    tuple
        (list of `Panel`, list of the names left out for want of room).
    """
    md = model_description
    states = [u.variable.derivative.name for u in md.derivatives]
    state_set = set(states)
    outputs = [v.name for v in md.modelVariables if v.causality == "output"
               and v.name not in state_set and split_sens(v.name)[0] is None
               and not v.name.startswith("cs_")
               and not any(fnmatch.fnmatchcase(v.name, d) for d in DIAGNOSTICS + (DRAWING,))]
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    roles = classify_states(md)
    if roles is None:        # the roles cannot be told: the states only if nothing else
        costs = []
        rest = [] if outputs or inputs else [s for s in states if split_sens(s)[0] is None]
    else:
        costs, rest = roles["costs"], roles["coordinates"] + roles["others"]
    names = list(dict.fromkeys(costs + outputs + inputs + rest))
    cost_sensitivities = [v.name for v in md.modelVariables
                          if costs and v.name.startswith(f"d({costs[0]})/d(")
                          and v.causality == "output"]
    room = MAX_PANELS - (1 if cost_sensitivities else 0)
    panels = [Panel(n, (n,)) for n in names[:room]]
    if cost_sensitivities:
        panels.append(Panel(f"d({costs[0]})/d(p), each scaled to 1",
                            tuple(cost_sensitivities), normalised=True))
    return panels, names[room:]


def chosen_panels(model_description, patterns, where="--plot", fmu="the FMU"):
    """The panels for names or glob patterns: one per variable matched, in order.

    Parameters
    ----------
    model_description : fmpy.model_description.ModelDescription
        The FMU's model description.
    patterns : list of str
        Variable names or `fnmatch` patterns (``theta``, ``lambda_*``,
        ``d(J)/d(*)``), matched against `plottable_names`.
    where : str, optional
        How the patterns were given, for messages (default "--plot").
    fmu : str, optional
        The FMU's name, for messages.

    Returns
    -------
    list of Panel

    Raises
    ------
    PlotSelectionError
        If a pattern matches no variable (naming the closest ones) or more
        than `MAX_PANELS` are selected.
    """
    names = plottable_names(model_description)
    chosen = []
    for pattern in patterns:
        matched = [n for n in names if fnmatch.fnmatchcase(n, pattern)]
        if not matched:
            close = difflib.get_close_matches(pattern, names, n=3, cutoff=0.0)
            raise PlotSelectionError(
                f"{where} {pattern!r} matches no variable of {fmu}; closest: "
                f"{', '.join(close) if close else '(none: the FMU has no outputs)'}")
        chosen.extend(matched)
    chosen = list(dict.fromkeys(chosen))
    if len(chosen) > MAX_PANELS:
        raise PlotSelectionError(
            f"{where} {' '.join(patterns)} selects {len(chosen)} variables, more than the "
            f"{MAX_PANELS} panels of one figure: name fewer")
    return [Panel(n, (n,)) for n in chosen]


def trajectories_figure(res, units, panels, title):
    """The figure of codesign simulate: one panel per `Panel`, titles wrapped.

    Parameters
    ----------
    res : numpy.ndarray
        A structured simulation result, "time" first (`FMURunner.simulate`),
        with every signal of the panels.
    units : dict
        {variable: unit or None}, for the axis labels.
    panels : list of Panel
        What to draw (`default_panels`, `chosen_panels`).
    title : str
        The figure's title (followed by ": trajectories").

    Returns
    -------
    matplotlib.figure.Figure
        The figure; the caller saves and closes it.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = res["time"]
    cols = 3 if len(panels) > 4 else 2
    rows = max(1, math.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows + 0.5),
                             constrained_layout=True, squeeze=False)
    fig.suptitle(f"{title}: trajectories")
    flat = list(axes.flat)
    for ax, panel in zip(flat, panels):
        if panel.normalised:
            for n in panel.signals:
                scale = float(np.max(np.abs(res[n]))) or 1.0
                unit = units.get(n) or ""
                ax.plot(t, res[n] / scale,
                        label=f"{n} / {scale:.3g}" + (f" {unit}" if unit else ""))
            ax.legend(fontsize=7)
            ylabel = "1"
        else:
            for n in panel.signals:
                ax.plot(t, res[n], label=n)
            ylabel = units.get(panel.signals[0]) or ""
        ax.set(title=textwrap.fill(panel.title, TITLE_WIDTH), xlabel="t [s]", ylabel=ylabel)
        ax.grid(True, alpha=0.3)
    for ax in flat[len(panels):]:
        ax.set_visible(False)
    return fig
