"""The figure of `codesign simulate`: by default the cost, the outputs the model
declares and the coordinates (checked against the model object itself, not the
FMU), titles that fit their panels, and `--plot` to choose the panels by names
or glob patterns, with one clear error line for a name the FMU does not have."""
import fmpy
import numpy as np
import pytest

from conftest import DOUBLE_SLIDER
from codesign.generator.loading import load_model
from codesign.optimizer import FMURunner
from codesign.optimizer.cli import main
from codesign.optimizer.simulate_plots import (MAX_PANELS, Panel, PlotSelectionError,
                                               chosen_panels, classify_states, default_panels,
                                               trajectories_figure)
from third_party.build import build_bouncing_ball_fmu


@pytest.fixture(scope="module")
def multibody(build_fmu):
    return build_fmu(DOUBLE_SLIDER, "multibody-pd", "all").path


def _figure(fmu, panels):
    with FMURunner(fmu) as r:
        names = list(dict.fromkeys(n for p in panels for n in p.signals))
        res = r.simulate(outputs=names, relative_tolerance=1e-6)
        units = {n: v.unit for n, v in r.variables.items()}
    return res, units, trajectories_figure(res, units, panels, "double slider")


def test_the_default_panels_are_the_cost_the_declared_outputs_and_the_coordinates(multibody):
    model = load_model(DOUBLE_SLIDER, "multibody-pd")      # the reference: the model itself
    md = fmpy.read_model_description(str(multibody))
    states = {u.variable.derivative.name for u in md.derivatives}
    coordinates = [str(q) for q in model.all_coordinates() if str(q) in states]  # the free ones
    expected = ([c.name for c in model.costs] + [o.name for o in model.outputs] + coordinates)
    assert len(expected) + 1 <= MAX_PANELS
    panels, left_out = default_panels(md)
    assert left_out == []
    res, units, fig = _figure(multibody, panels)
    axes = [a for a in fig.axes if a.get_visible()]
    assert [a.get_title() for a in axes[:-1]] == expected
    assert axes[-1].get_title().replace("\n", " ") == "d(J)/d(p), each scaled to 1"
    for ax, name in zip(axes, expected):
        (line,) = ax.lines
        assert np.array_equal(line.get_ydata(), res[name])
        assert ax.get_ylabel() == (units[name] or "") and ax.get_xlabel() == "t [s]"
    sensitivities = [f"d(J)/d({p.name})" for p in model.design_variables]
    assert [ln.get_label().split(" / ")[0] for ln in axes[-1].lines] == sensitivities
    for ln, n in zip(axes[-1].lines, sensitivities):
        assert np.allclose(ln.get_ydata(), res[n] / np.max(np.abs(res[n])), rtol=0, atol=1e-15)


def test_every_title_fits_its_panel(multibody):
    """Drawn, each title is no wider than its axes (the former figure's
    'sensitivities of J, each over its largest size' ran past the figure)."""
    md = fmpy.read_model_description(str(multibody))
    panels, _ = default_panels(md)
    # and a long title of a variable's name without spaces, which is wrapped too
    panels = panels[:-2] + [Panel("d(constraint_velocity_norm_of_the_rod)/d(L)", ("u",)),
                            panels[-1]]
    _, _, fig = _figure(multibody, panels)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        if ax.get_visible():
            assert (ax.title.get_window_extent(renderer).width
                    <= ax.get_window_extent(renderer).width), ax.get_title()


def test_the_roles_of_the_states_come_from_the_model_structure(build_fmu):
    md = fmpy.read_model_description(str(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path))
    assert classify_states(md) == {"coordinates": ["theta"], "velocities": ["dtheta"],
                                   "costs": ["J"], "others": []}


def test_an_fmu_without_dependencies_gets_its_outputs(tmp_path):
    md = fmpy.read_model_description(str(build_bouncing_ball_fmu(tmp_path)))
    panels, left_out = default_panels(md)
    assert [p.title for p in panels] == ["h", "v", "energy"] and left_out == []


def test_plot_chooses_the_panels_by_names_and_patterns(multibody, tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", str(multibody), "--output-dir", str(out), "--plot", "u",
                 "lambda_*", "d(J)/d(k*)"]) == 0
    assert (out / "trajectories.png").is_file()
    md = fmpy.read_model_description(str(multibody))
    titles = [p.title for p in chosen_panels(md, ["u", "lambda_*", "d(J)/d(k*)"])]
    assert titles == ["u", "lambda_rod_slider1_x", "lambda_rod_slider1_y",
                      "lambda_rod_slider2_x", "lambda_rod_slider2_y", "d(J)/d(k)"]
    header = (out / "trajectories.csv").read_text().splitlines()[0].split(",")
    assert set(titles) <= set(header)


def test_an_unknown_plot_name_is_one_error_line_with_the_closest_names(multibody, tmp_path,
                                                                        capsys):
    out = tmp_path / "sim"
    assert main(["simulate", str(multibody), "--output-dir", str(out), "--plot", "theta",
                 "thetaa"]) == 2
    captured = capsys.readouterr()
    assert captured.err == (f"codesign: error: --plot 'thetaa' matches no variable of "
                            f"{multibody.name}; closest: theta, thetad, dtheta\n")
    assert captured.out == "" and not out.exists()        # refused before anything ran
    with pytest.raises(PlotSelectionError, match=f"selects .* more than the {MAX_PANELS} "
                                                 "panels of one figure"):
        chosen_panels(fmpy.read_model_description(str(multibody)), ["d(*"])


def test_help_says_what_the_default_is(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--plot NAME [NAME ...]" in text
    assert "Default: the cost integrals, the outputs the model declares" in text
