"""Smoke run of benchmarks/optimizer_overhead.py --quick."""
import json
import subprocess
import sys

from conftest import DOUBLE_SLIDER, ROOT


def test_optimizer_overhead_benchmark_quick(tmp_path, build_fmu):
    fmu = build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path      # the session's
    proc = subprocess.run([sys.executable, "benchmarks/optimizer_overhead.py", "--quick",
                           "--output-dir", str(tmp_path), "--fmu", str(fmu)],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    row = json.loads((tmp_path / "results.json").read_text())["rows"][0]
    assert row["runner_ms"] > 0 and row["simulate_fmu_ms"] > 0 and row["cached_us"] > 0
    assert row["study_wall_s"] > 0 and set(row["study_simulations"]) == {"popt", "vopt",
                                                                          "sopt", "topt",
                                                                          "pareto"}
    assert row["sweep_serial_s"] > 0 and row["sweep_pool_s"] > 0
    assert "speed-up" in proc.stdout and "simulate_fmu" in proc.stdout
    assert (tmp_path / "optimizer_overhead.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "study" / "results.json").exists()
    # the figure's content, from the function that drew the PNG: the measured times
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import optimizer_overhead
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    fig = optimizer_overhead.figure(row)
    one, sweep = fig.axes
    assert one.get_title() == "one simulation" and one.get_ylabel() == "ms"
    assert [b.get_height() for b in one.patches] == [row["runner_ms"], row["simulate_fmu_ms"]]
    assert sweep.get_ylabel() == "s" and f"speed-up {row['speedup']:.2f}" in sweep.get_title()
    assert [b.get_height() for b in sweep.patches] == [
        row["sweep_serial_s"], row["sweep_pool_s"], row["sweep_pool_cold_s"]]
    assert [t.get_text() for t in sweep.get_xticklabels()][1] == f"pool x{row['pool_workers']}"
