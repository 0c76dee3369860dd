"""A study folder is no silent trap (issue 29): one study at a time writes it (a lock
that a killed study does not leave behind), --resume keeps a stage only for the same
study, FMU and run options and only as it was written, a damaged results.json is one
line naming it, a full disk names the file and keeps the previous results, a study
that fails at once leaves no folder, and pool workers die with their parent.

All on the hand-written oscillator (J(c) = c / (2k) + 1 / (2c), its P-opt takes a
second): a popt stage and a sampling stage around it."""
import errno
import json
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from codesign.optimizer.errors import OptimizerError, StageError
from codesign.optimizer.study import run_study
from codesign.optimizer.study import stages as stages_module
from codesign.optimizer.study.folder import LOCK_NAME, StudyLock
from codesign.optimizer.study.spec import parse_study
from conftest import ROOT
from third_party.build import build_oscillator_fmu, oscillator_study_text

K = 4.0
C_OPT = 2.0                      # sqrt(K): the minimum of J(c)


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    return build_oscillator_fmu(tmp_path_factory.mktemp("oscillator"))


def study(fmu, folder, name="two_stages"):
    text = oscillator_study_text(fmu, K) + textwrap.dedent(f"""\
        [study]
        name = "{name}"
        [[stage]]
        name = "sampling"
        type = "sampling"
        box = {{ c = [-0.1, 0.1] }}
        sampling = {{ samples = 3 }}
        [parallel]
        workers = 1
        """)
    return parse_study(text, folder / f"{name}.toml")


def run(spec, out, **kw):
    lines = []
    results, *_ = run_study(spec, out, log=lines.append, **kw)
    return results, lines


@pytest.fixture(scope="module")
def finished(oscillator, tmp_path_factory):
    """A finished run's folder and its results.json text (copied by each test that edits it)."""
    folder = tmp_path_factory.mktemp("finished")
    spec = study(oscillator, folder)
    results, _ = run(spec, folder / "out")
    return spec, (folder / "out" / "results.json").read_text(), results


def copy_of(finished, tmp_path, text=None):
    spec, original, _ = finished
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text(original if text is None else text)
    return spec, out


# ---- 6: the lock -----------------------------------------------------------------------------

HOLDER = """\
import sys, time
from codesign.optimizer.study.folder import StudyLock
StudyLock(sys.argv[1], "holder", print).acquire()
print("locked", flush=True)
time.sleep(600)
"""


def _hold_lock(folder):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_study_in_a_folder_a_running_one_holds_is_refused(oscillator, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    holder = _hold_lock(out)
    try:
        with pytest.raises(OptimizerError) as info:
            run(study(oscillator, tmp_path, "second"), out)
    finally:
        holder.kill()
        holder.wait()
    msg = str(info.value)
    assert "\n" not in msg
    assert f"{out} is in use by study 'holder' (pid {holder.pid} on " in msg
    assert os.uname().nodename in msg and "started 20" in msg
    assert not (out / "results.json").exists()          # nothing of the second one written


def test_a_lock_left_by_a_killed_study_is_taken_over_with_a_line(oscillator, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    holder = _hold_lock(out)
    holder.send_signal(signal.SIGKILL)                   # as kill -9: no cleanup at all
    holder.wait()
    assert (out / LOCK_NAME).exists()                    # the file stays, the lock does not
    results, lines = run(study(oscillator, tmp_path), out)
    took = [line for line in lines if "took over the lock" in line]
    assert len(took) == 1 and f"study 'holder' (pid {holder.pid} on " in took[0]
    assert results["popt"]["design"]["c"] == pytest.approx(C_OPT, rel=1e-4)
    assert not (out / LOCK_NAME).exists()                # released at the end


@pytest.mark.parametrize("ending", [RuntimeError("the lab is on fire"), KeyboardInterrupt()],
                         ids=["error", "interrupt"])
def test_the_lock_is_released_when_a_study_ends_badly(oscillator, tmp_path, monkeypatch, ending):
    def fails(ctx, stage):
        raise ending
    monkeypatch.setitem(stages_module.STAGES, "sampling", fails)
    out = tmp_path / "out"
    with pytest.raises((StageError, KeyboardInterrupt)):
        run(study(oscillator, tmp_path), out)
    assert (out / "results.json").exists() and not (out / LOCK_NAME).exists()
    StudyLock(out, "next", print).acquire().release()    # free for the next study


# ---- 7: what --resume keeps ------------------------------------------------------------------

def test_resume_reruns_the_stages_of_a_run_with_other_run_options(oscillator, tmp_path):
    spec = study(oscillator, tmp_path)
    out = tmp_path / "out"
    capped, _ = run(spec, out, max_iterations=1)
    assert capped["popt"]["status"] == "iteration limit"
    again, lines = run(spec, out, resume=True)
    assert not any(": kept from" in line for line in lines)
    why = [line for line in lines if line.startswith("popt: not kept from")]
    assert len(why) == 1 and "max_iterations 1 there, None now" in why[0], lines
    assert again["popt"]["status"] == "converged"
    assert again["popt"]["design"]["c"] == pytest.approx(C_OPT, rel=1e-4)
    kept, lines = run(spec, out, resume=True)            # same options now: kept
    assert sum(": kept from" in line for line in lines) == 2
    assert kept["popt"]["wall_s"] == again["popt"]["wall_s"]


def test_resume_reruns_a_stage_whose_entry_was_edited(finished, tmp_path):
    data = json.loads(finished[1])
    data["popt"]["cost"] = -1.0                          # a hand-edited number, hash intact
    spec, out = copy_of(finished, tmp_path, json.dumps(data, indent=2))
    results, lines = run(spec, out, resume=True)
    why = [line for line in lines if line.startswith("popt: not kept from")]
    assert len(why) == 1 and "changed after it was written" in why[0]
    assert results["popt"]["cost"] == pytest.approx(K ** -0.5, rel=1e-6)    # J(2) = 0.5
    assert json.loads((out / "results.json").read_text())["popt"]["cost"] > 0


def test_resume_reruns_an_incomplete_entry_instead_of_failing_later(finished, tmp_path):
    data = json.loads(finished[1])
    del data["popt"]["design"]["c"]                      # the sampling stage reads it
    spec, out = copy_of(finished, tmp_path, json.dumps(data))
    results, lines = run(spec, out, resume=True)
    assert any(line.startswith("popt: not kept from") and "lacks a value of c" in line
               for line in lines), lines
    assert results["sampling"]["design"]["c"] == pytest.approx(C_OPT, rel=1e-4)


def test_an_unchanged_folder_resumes_every_stage(finished, tmp_path):
    spec, out = copy_of(finished, tmp_path)
    results, lines = run(spec, out, resume=True)
    assert sum(": kept from" in line for line in lines) == 2
    assert results["popt"]["wall_s"] == finished[2]["popt"]["wall_s"]


# ---- 10: a damaged results.json --------------------------------------------------------------

DAMAGED = {
    "a list": ("[]", "it holds a list, not a table of stage entries"),
    "null": ("null", "it holds null"),
    "a string": ('"results"', "it holds a string"),
    "an entry that is a number": ('{"popt": 1}', "its entry 'popt' is a number, not a table"),
    "a study that is a string": ('{"popt": {"design": {"c": 1.0}, "study": "x"}}',
                                 "its entry 'popt' has no `study` table"),
    "empty": ("", "it is empty"),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\xff\xfe", "it is not UTF-8 text"),
    "cut short": (None, "it is not valid JSON ("),
}


@pytest.mark.parametrize("kind", list(DAMAGED))
def test_a_damaged_results_file_is_one_line_naming_it(finished, tmp_path, kind):
    content, expected = DAMAGED[kind]
    spec, out = copy_of(finished, tmp_path)
    path = out / "results.json"
    if content is None:
        content = finished[1][:len(finished[1]) // 2]
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    before = path.read_bytes()
    with pytest.raises(OptimizerError) as info:
        run(spec, out, resume=True)
    msg = str(info.value)
    assert "\n" not in msg and f"--resume: {path} is damaged: " in msg
    assert expected in msg
    assert "remove it, or run without --resume" in msg
    assert path.read_bytes() == before                   # left as it was


# ---- 9: a full disk --------------------------------------------------------------------------

def _full_disk_from(monkeypatch, writes_allowed):
    """Path.write_text of results.json.tmp: `writes_allowed` succeed, then half a file and ENOSPC."""
    real = pathlib.Path.write_text
    calls = []

    def write_text(self, data, *args, **kwargs):
        if self.name != "results.json.tmp":
            return real(self, data, *args, **kwargs)
        calls.append(self)
        if len(calls) <= writes_allowed:
            return real(self, data, *args, **kwargs)
        real(self, data[:len(data) // 2], *args, **kwargs)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(pathlib.Path, "write_text", write_text)


def test_a_full_disk_names_the_file_and_keeps_the_previous_results(oscillator, tmp_path,
                                                                     monkeypatch):
    _full_disk_from(monkeypatch, writes_allowed=1)       # popt's results go, sampling's not
    out = tmp_path / "out"
    with pytest.raises(OptimizerError) as info:
        run(study(oscillator, tmp_path), out)
    msg = str(info.value)
    assert "\n" not in msg
    assert f"cannot write {out / 'results.json'}: No space left on device" in msg
    assert not (out / "results.json.tmp").exists()
    previous = json.loads((out / "results.json").read_text())
    assert list(previous) == ["popt"]                    # intact, as the first write left it
    assert previous["popt"]["design"]["c"] == pytest.approx(C_OPT, rel=1e-4)


# ---- 14: a study that fails at once ----------------------------------------------------------

def test_a_study_whose_first_stage_fails_leaves_no_folder(oscillator, tmp_path, monkeypatch):
    def fails(ctx, stage):
        raise RuntimeError("the lab is on fire")
    monkeypatch.setitem(stages_module.STAGES, "popt", fails)
    out = tmp_path / "new" / "out"
    with pytest.raises(StageError, match="the lab is on fire"):
        run(study(oscillator, tmp_path), out)
    assert not (tmp_path / "new").exists()
    existing = tmp_path / "existing"
    existing.mkdir()
    with pytest.raises(StageError):
        run(study(oscillator, tmp_path), existing)
    assert list(existing.iterdir()) == []                # no results.json of {}


# ---- 19: the header says what the tolerance does --------------------------------------------

def test_the_header_says_the_fmus_own_co_simulation_decides_on_its_tolerance(oscillator,
                                                                            tmp_path):
    spec = parse_study(oscillator_study_text(oscillator, K, path="cs"), tmp_path / "cs.toml")
    _, lines = run(spec, tmp_path / "cs", max_iterations=1)
    header = next(line for line in lines if line.startswith("simulating with"))
    assert "rtol 1e-10 (" not in header
    assert "the FMU's own step control" in header and "1e-10" in header
    spec = parse_study(oscillator_study_text(oscillator, K), tmp_path / "me.toml")
    _, lines = run(spec, tmp_path / "me", max_iterations=1)
    header = next(line for line in lines if line.startswith("simulating with"))
    assert "Model Exchange, fmpy CVode at rtol 1e-10" in header


# ---- 8: pool workers die with their parent ---------------------------------------------------

POOL = """\
import sys, time
from codesign.optimizer.parallel import ProcessMap
m = ProcessMap(sys.argv[1], workers=2)
m.warm()
print(" ".join(str(p) for p in m._pool._processes), flush=True)
time.sleep(600)
"""


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"     # a zombie has ended
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_pool_workers_exit_when_their_parent_is_killed(oscillator):
    proc = subprocess.Popen([sys.executable, "-c", POOL, str(oscillator)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 5
    while any(_alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.05)
    left = [p for p in pids if _alive(p)]
    for p in left:                                       # do not leave them behind
        os.kill(p, signal.SIGKILL)
    assert not left, f"worker(s) {left} outlived their parent"


def test_resume_refuses_the_stages_of_a_changed_python_file_the_study_names(oscillator,
                                                                          tmp_path):
    hook = tmp_path / "limits.py"
    hook.write_text("def damping(design):\n    return design['c']\n")
    text = oscillator_study_text(oscillator, K) + textwrap.dedent("""\
        [[constraint]]
        name = "c >= 0.3"
        kind = "function"
        function = "limits.py:damping"
        lower = 0.3
        """)
    spec = parse_study(text, tmp_path / "hooked.toml")
    out = tmp_path / "out"
    first, _ = run(spec, out)
    _, lines = run(spec, out, resume=True)
    assert any(": kept from" in line for line in lines)           # unchanged: kept
    hook.write_text("def damping(design):\n    return design['c'] - 1.0\n")   # another limit
    with pytest.raises(OptimizerError, match="hash differs: the Python files it names"):
        run(spec, out, resume=True)
    assert json.loads((out / "results.json").read_text())["popt"]["wall_s"] == \
        first["popt"]["wall_s"]                                    # refused, not overwritten
