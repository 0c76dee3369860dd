"""Figures of the chapter 5 study (thesis Figs. 5.2-5.21), imported lazily.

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
