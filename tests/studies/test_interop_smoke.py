"""Smoke run of benchmarks/interop.py --quick: every importer is reported
(ok, failed or missing), and the ones found agree with fmpy."""
import json
import subprocess
import sys

from conftest import ROOT


def test_interop_quick(tmp_path, fmu_cache):
    proc = subprocess.run([sys.executable, "benchmarks/interop.py", "--quick", "--output-dir",
                           str(tmp_path), "--results-file", str(tmp_path / "interop.md"),
                           "--fmu-cache", str(fmu_cache)],           # the session's FMUs
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr
    record = json.loads((tmp_path / "results.json").read_text())
    tools = {r["tool"] for r in record["rows"]}
    assert {"fmusim", "fmusim-rs", "fmuCheck", "OMSimulator"} <= tools
    # an importer's own integrator sets its accuracy: fmuCheck's Model Exchange is
    # forward Euler; OMSimulator 3.0's Model Exchange passes the start time of its step
    # to fmi2SetTime (docs/fmu.md, known importer problems)
    limits = {("fmuCheck", "me"): 1e-3, ("OMSimulator", "me"): 5e-2}
    for r in record["rows"]:
        assert r["status"] in ("ok", "failed", "missing"), r
        if r["status"] == "ok" and r["difference"] is not None:
            assert r["difference"] < limits.get((r["tool"], r["interface"]), 1e-4), r
    assert "| importer |" in (tmp_path / "interop.md").read_text()
