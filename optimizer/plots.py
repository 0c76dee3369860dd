"""Figures of the chapter 5 study (thesis Figs. 5.2-5.21) and of the chapter 6
loader study (Figs. 6.3-6.20, `plot_loader_study`), imported lazily.

Per design (popt, vopt, sopt, topt) one PNG with: slider position, slider
velocity vs desired, theta_L and dtheta_L, the variability band of the
velocity (v1 + V^l .. v1 + V^u, eq. 4.2-4.5 with the study's Delta L) and
the control input; plus one comparison PNG of all designs.
"""
from __future__ import annotations

from .objectives import Signal, sens, variability

TITLES = {"popt": "optimal tracking (P-opt)", "vopt": "optimal variability (V-opt)",
          "sopt": "optimal sensitivity (S-opt)", "topt": "optimal manufacturability (T-opt)"}


def _design_figure(path, label, tr, cfg, variations, ends=None, tolerances=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = tr.time
    v, vd = cfg.tracking
    fig, axes = plt.subplots(3, 2, figsize=(11, 10), constrained_layout=True)
    fig.suptitle(f"double slider, {TITLES.get(label, label)}")
    ax = axes[0, 0]
    ax.plot(t, tr["x1"], label="x1")
    if ends:
        for e, d in zip(ends, tolerances):
            ax.plot(e.time, e["x1"], ":", label=f"x1, L {d:+.3g}")
    ax.set(title="position of slider 1", xlabel="t [s]", ylabel="m")
    ax.legend()
    ax = axes[0, 1]
    ax.plot(t, tr[v], label=v)
    ax.plot(t, tr[vd], "--", label=vd)
    ax.set(title="velocity and desired velocity", xlabel="t [s]", ylabel="m/s")
    ax.legend()
    ax = axes[1, 0]
    for var, p in cfg.sensitivity_signals:
        ax.plot(t, tr[sens(var, p)], label=sens(var, p))
    ax.set(title="sensitivities to L", xlabel="t [s]")
    ax.legend()
    ax = axes[1, 1]
    vu, vl = variability(tr, Signal(v), variations)
    ax.fill_between(t, tr[v] + vl, tr[v] + vu, color="C1", alpha=0.4,
                    label=f"{v} + [V^l, V^u]")
    ax.plot(t, tr[v], "C0", lw=0.8, label=v)
    (p, (dl, du)), = variations.items()
    ax.set(title=f"variability of the velocity, Delta {p} = [{dl:+.3g}, {du:+.3g}]",
           xlabel="t [s]", ylabel="m/s")
    ax.legend()
    ax = axes[2, 0]
    ax.plot(t, tr["u"])
    ax.set(title="control input", xlabel="t [s]", ylabel="N m")
    ax = axes[2, 1]
    ax.plot(t, vu - vl)
    ax.set(title=f"width of the variability band of {v}", xlabel="t [s]", ylabel="m/s")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _comparison(path, trajs, cfg):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    v, vd = cfg.tracking
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    for label in ("popt", "vopt", "sopt"):
        tr = trajs[label]
        axes[0, 0].plot(tr.time, tr[v] - tr[vd], label=label)
        var, p = cfg.sensitivity_signals[0]
        axes[0, 1].plot(tr.time, tr[sens(var, p)], label=label)
        var, p = cfg.sensitivity_signals[1]
        axes[1, 0].plot(tr.time, tr[sens(var, p)], label=label)
        axes[1, 1].plot(tr.time, tr["u"], label=label)
    for ax, title in zip(axes.flat, (f"tracking error {v} - {vd}",
                                     sens(*cfg.sensitivity_signals[0]),
                                     sens(*cfg.sensitivity_signals[1]), "control input u")):
        ax.set(title=title, xlabel="t [s]")
        ax.legend()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_study(out, trajs, ends, results, cfg, variations):
    pngs = []
    for label, tr in trajs.items():
        extra = {}
        if label == "topt":
            (_, tol), = results["topt"]["tolerances"].items()
            extra = dict(ends=ends, tolerances=tol)
        pngs.append(_design_figure(out / f"{label}.png", label, tr, cfg, variations, **extra))
    pngs.append(_comparison(out / "comparison.png", trajs, cfg))
    return pngs


# ---- chapter 6: the construction loader (thesis Figs. 6.3-6.20) ---------------------------

LOADER_TITLES = {"popt": "controller optimisation for bucket levelling (P-opt, Figs. 6.3-6.5)",
                 "popt_int": "integrated design for bucket levelling (P-opt int, Figs. 6.6-6.10)",
                 "sopt_int": "sensitivity-optimised integrated design (S-opt int, Figs. 6.11-6.15)",
                 "topt": "optimal manufacturability (T-opt, Figs. 6.16-6.20)"}


def _loader_figure(path, label, tr, cfg, corners=()):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    t = tr.time
    v = cfg.signal
    fig, axes = plt.subplots(3, 2, figsize=(11, 10), constrained_layout=True)
    fig.suptitle(f"construction loader, {LOADER_TITLES.get(label, label)}")
    panels = [
        (axes[0, 0], "th2", "trajectory of the boom (angle th2)", "deg", np.degrees),
        (axes[0, 1], v, "trajectory of the bucket (angle th7)", "mrad", lambda a: 1e3 * a),
        (axes[1, 0], sens(v, "x_A"), "sensitivity of the bucket angle to x_A", "rad/m", None),
        (axes[1, 1], sens(v, "y_A"), "sensitivity of the bucket angle to y_A", "rad/m", None),
        (axes[2, 0], "u", "control input u (u > 0 pulls the tilt piston in)", "kN",
         lambda a: 1e-3 * a)]
    for ax, name, title, unit, conv in panels:
        conv = conv or (lambda a: a)
        ax.plot(t, conv(tr[name]), label="nominal" if corners else name)
        if name not in ("th2",):
            for off, e in corners:
                tag = ", ".join(f"{p} {d * 1e3:+.1f} mm" for p, d in off.items())
                ax.plot(e.time, conv(e[name]), ":", lw=1, label=tag)
        ax.set(title=title, xlabel="t [s]", ylabel=unit)
        if corners and name != "th2":
            ax.legend(fontsize=7)
    ax = axes[2, 1]
    ax.plot(tr["x7"], tr["y7"], label="bucket centre of mass")
    ax.set(title="path of the bucket's centre of mass", xlabel="x [m]", ylabel="y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _loader_comparison(path, trajs, cfg):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    v = cfg.signal
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), constrained_layout=True)
    for label in ("popt", "popt_int", "sopt_int"):
        tr = trajs[label]
        axes[0, 0].plot(tr.time, 1e3 * tr[v], label=label)
        axes[0, 1].plot(tr.time, tr[sens(v, "x_A")], label=label)
        axes[1, 0].plot(tr.time, tr[sens(v, "y_A")], label=label)
        axes[1, 1].plot(tr.time, 1e-3 * tr["u"], label=label)
    for ax, title in zip(axes.flat, ("bucket angle th7 [mrad]", sens(v, "x_A") + " [rad/m]",
                                     sens(v, "y_A") + " [rad/m]", "control input u [kN]")):
        ax.set(title=title, xlabel="t [s]")
        ax.legend()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_loader_study(out, trajs, corners, results, cfg):
    pngs = [_loader_figure(out / f"{label}.png", label, tr, cfg,
                           corners=corners if label == "topt" else ())
            for label, tr in trajs.items()]
    pngs.append(_loader_comparison(out / "comparison.png", trajs, cfg))
    return pngs
