"""Smoke run of benchmarks/optimizer_overhead.py --quick."""
import json
import subprocess
import sys

from conftest import ROOT


def test_optimizer_overhead_benchmark_quick(tmp_path):
    proc = subprocess.run([sys.executable, "benchmarks/optimizer_overhead.py", "--quick",
                           "--output-dir", str(tmp_path)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    row = json.loads((tmp_path / "results.json").read_text())["rows"][0]
    assert row["runner_ms"] > 0 and row["simulate_fmu_ms"] > 0 and row["cached_us"] > 0
    assert row["study_wall_s"] > 0 and set(row["study_simulations"]) == {"popt", "vopt",
                                                                          "sopt", "topt",
                                                                          "pareto"}
    assert row["sweep_serial_s"] > 0 and row["sweep_pool_s"] > 0
    assert "speed-up" in proc.stdout and "simulate_fmu" in proc.stdout
    assert (tmp_path / "optimizer_overhead.png").stat().st_size > 10_000
    assert (tmp_path / "study" / "results.json").exists()
