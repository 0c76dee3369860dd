"""The limits of a study file (docs/studies.md#limits), checked when it is loaded: the
output points of every time grid, the stop time, the samples of a box and the size of
a full grid, a box's corners, the points of a front, refine rounds and chains.  A file
and a command-line override go through the same check.

Each limit is tested at its edge: the largest value allowed loads, the next one is one
error naming the file, the table or stage, the key, the value and the limit.  The
numbers of points are counted by hand: stop_time / output_interval + 1.
"""
import textwrap

import pytest

from codesign.optimizer.cli import main as codesign_main
from codesign.optimizer.errors import StudyFileError
from codesign.optimizer.study.preflight import check_study
from codesign.optimizer.study.spec import (MAX_CORNERS, MAX_FRONT_POINTS, MAX_OUTPUT_POINTS,
                                           MAX_SAMPLES, parse_study)
from third_party.build import build_oscillator_fmu

HEAD = """\
[model]
fmu = "x.fmu"
[design]
L = {}
M = {}
[[stage]]
name = "popt"
type = "popt"
"""


def parse(text, overrides=()):
    return parse_study(textwrap.dedent(text), "limits.toml", overrides)


def refused(text, overrides=()):
    with pytest.raises(StudyFileError) as info:
        parse(text, overrides)
    message = str(info.value)
    assert "\n" not in message and message.startswith("limits.toml: ")
    return message


def simulation(stop_time, interval):
    return HEAD + f"[simulation]\nstop_time = {stop_time!r}\noutput_interval = {interval!r}\n"


# ---- time grids --------------------------------------------------------------------------
def test_the_output_points_limit_is_exact():
    # 2 s at 2 / (MAX - 1) s: MAX points (0 and the MAX - 1 intervals' ends) load
    parse(simulation(2.0, 2.0 / (MAX_OUTPUT_POINTS - 1)))
    message = refused(simulation(2.0, 2.0 / MAX_OUTPUT_POINTS))
    assert message.startswith("limits.toml: [simulation]: output_interval = 2e-05 with "
                              "stop_time = 2 gives 1e+05 output points; allowed: at most "
                              f"{MAX_OUTPUT_POINTS}")


def test_a_tiny_output_interval_is_refused_before_anything_is_allocated():
    # the campaign's reproduction: 1e-12 allocated 14.6 TiB
    message = refused(simulation(2.0, 1e-12))
    assert "output_interval = 1e-12 with stop_time = 2 gives 2e+12 output points" in message
    assert "points x outputs x 8 bytes" in message


def test_an_output_interval_longer_than_the_stop_time_is_refused():
    parse(simulation(2.0, 2.0))
    assert "output_interval = 3 is longer than stop_time = 2" in refused(simulation(2.0, 3.0))


def test_a_huge_stop_time_is_refused_at_load_time():
    # the campaign's reproduction: 1e300 reached CVODE, which printed an [ERROR] line
    message = refused(HEAD + "[simulation]\nstop_time = 1e300\n")
    assert message == ("limits.toml: [simulation]: key 'stop_time' must be at most 1e+09 s "
                       "(a longer run is a mistyped exponent), got 1e+300")
    parse(HEAD + "[simulation]\nstop_time = 1e9\n")


def test_stage_and_plot_grids_are_checked_against_the_stop_time():
    text = simulation(2.0, 0.01)
    message = refused(text, ["stage.popt.simulation.output_interval=1e-9"])
    assert message.startswith("limits.toml: [[stage]] 'popt': simulation.output_interval = "
                              "1e-09 with stop_time = 2 gives 2e+09 output points")
    message = refused(text + "[report]\nplot_interval = 1e-9\n")
    assert message.startswith("limits.toml: [report]: plot_interval = 1e-09 with stop_time")


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


def test_without_a_stop_time_the_grid_is_checked_against_the_fmus(oscillator):
    # oscillator.fmu's DefaultExperiment stops at 20 s
    text = HEAD.replace('"x.fmu"', f'"{oscillator}"').replace("L = {}\nM = {}", (
        "c = { lower = 0.2, upper = 10.0, start = 0.5 }")) + "[simulation]\n"
    check_study(parse(text + "output_interval = 0.01\n"))
    with pytest.raises(StudyFileError) as info:
        check_study(parse(text + "output_interval = 1e-12\n"))
    assert str(info.value) == (
        "limits.toml: [simulation]: output_interval = 1e-12 with oscillator.fmu's default "
        f"stop time = 20 gives 2e+13 output points; allowed: at most {MAX_OUTPUT_POINTS} (a "
        "trajectory holds points x outputs x 8 bytes: 80 MB at 100 outputs)")


# ---- samples, grids, corners, fronts -----------------------------------------------------
TOPT = """\
[[stage]]
name = "topt"
type = "topt"
toleranced = ["L"]
"""


@pytest.mark.parametrize("samples", [1, MAX_SAMPLES + 1, 10 ** 12])
def test_samples_out_of_range_are_refused_in_the_file_and_as_an_override(samples):
    expected = f"limits.toml: [[stage]] 'topt' sampling: key 'samples' " + (
        f"must be at least 2 (both ends of a band), got {samples}" if samples < 2 else
        f"must be at most {MAX_SAMPLES} (each sample is a simulation), got {samples}")
    assert refused(HEAD + TOPT + f"sampling = {{ samples = {samples} }}\n") == expected
    assert refused(HEAD + TOPT, [f"stage.topt.sampling.samples={samples}"]) == expected
    parse(HEAD + TOPT + f"sampling = {{ samples = {MAX_SAMPLES} }}\n")
    parse(HEAD + TOPT, ["stage.topt.sampling.samples=2"])


def test_the_command_line_has_the_files_limits(capsys):
    for samples in (1, MAX_SAMPLES + 1):
        status = codesign_main(["study", "double-slider", "--samples", str(samples), "--check"])
        err = capsys.readouterr().err
        assert status == 2
        assert (f"--samples must be at least 2 (both band ends) and at most {MAX_SAMPLES} "
                f"(each a simulation), got {samples}") in err, err


def test_a_full_grid_is_counted_as_it_is_built():
    # 3 variables, samples = 1000: round(1000^(1/3)) = 10 per axis, 10^3 points: loads;
    # 4 variables, 10^8 samples: 100 per axis, 1e8 points: refused
    three = HEAD.replace("M = {}", "M = {}\nN = {}\nP = {}")
    stage = TOPT.replace('["L"]', '["L", "M", "N"]')
    parse(three + stage + 'sampling = { samples = 1000, method = "grid" }\n')
    message = refused(three + TOPT.replace('["L"]', '["L", "M", "N", "P"]')
                      + 'sampling = { samples = 100000, method = "grid" }\n')
    assert message == ("limits.toml: [[stage]] 'topt': sampling method = \"grid\" on 4 "
                       "variables with samples = 100000 is a grid of 18^4 = 1.05e+05 points; "
                       f"allowed: at most {MAX_SAMPLES} (each a simulation): give method = "
                       "\"halton\" or fewer samples")


def test_a_sampling_stage_counts_the_grid_of_its_box():
    # 4 variables: 50000 samples, round(50000^(1/4)) = 15 per axis, 15^4 = 50625 points
    # load; 100000 samples, 18 per axis, 18^4 = 104976 points are refused
    four = HEAD.replace("M = {}", "M = {}\nN = {}\nP = {}")
    box = four + ('[[stage]]\nname = "s"\ntype = "sampling"\naround = "popt"\n'
                  'box = { L = 0.1, M = 0.1, N = 0.1, P = 0.1 }\n')
    parse(box + 'sampling = { samples = 50000, method = "grid" }\n')
    message = refused(box + 'sampling = { samples = 100000, method = "grid" }\n')
    assert message.startswith("limits.toml: [[stage]] 's': sampling method = \"grid\" on 4 "
                              "variables with samples = 100000 is a grid of 18^4 = 1.05e+05")


def test_the_corners_of_a_box_are_limited():
    names = [f"p{k}" for k in range(11)]
    design = HEAD.replace("L = {}\nM = {}", "\n".join(f"{n} = {{}}" for n in names))
    stage = TOPT.replace('["L"]', str(names[:10]).replace("'", '"'))
    parse(design + stage)                                                   # 2^10 corners
    message = refused(design + TOPT.replace('["L"]', str(names).replace("'", '"')))
    assert message == ("limits.toml: [[stage]] 'topt': corners = true on 11 toleranced "
                       f"variables constrains 2^11 = 2048 corners; allowed: at most "
                       f"{MAX_CORNERS} (each is a simulation per iteration): give corners = "
                       "false or fewer toleranced variables")
    parse(design + TOPT.replace('["L"]', str(names).replace("'", '"')) + "corners = false\n")


def test_a_front_refine_rounds_and_chains_are_limited():
    front = HEAD + ('[[stage]]\nname = "front"\ntype = "pareto"\nreference = "popt"\n'
                    'signals = [["x", "L"]]\n')
    margins = ", ".join(["0.01"] * MAX_FRONT_POINTS)
    parse(front + f"margins = [{margins}]\n")
    message = refused(front + f"margins = [{margins}, 0.01]\n")
    assert message == (f"limits.toml: [[stage]] 'front': key 'margins' has "
                       f"{MAX_FRONT_POINTS + 1} margins; allowed: at most {MAX_FRONT_POINTS} "
                       "(each is a whole solve)")
    assert ("key 'chains' must be at most 1000 (each chain solves its margins in turn), got "
            "1001") in refused(front + "chains = 1001\n")
    assert "key 'refine_rounds' must be at least 0, got -1" in refused(
        HEAD + TOPT + "refine_rounds = -1\n")
    assert ("key 'refine_rounds' must be at most 100 (each round is a whole solve of the box), "
            "got 101") in refused(HEAD + TOPT + "refine_rounds = 101\n")
