"""Declared co-design studies: a TOML study file runs the thesis's whole chain
(P-opt, V-opt/S-opt, T-opt with sampling) and a Pareto front on any FMU.

  spec.py      the study file's format: every key declared once, validated
  preflight.py every stage's needs checked against the FMU before anything runs
  problems.py  from the declarations to the stages' design problems
  stages.py    one function per stage type: popt, vopt, sopt, topt, sampling, pareto
  engine.py    runs the stages in order, results.json after each, --resume
  report.py    trajectory CSVs, tables, the Pareto CSV
  plots.py     the figures
  hooks.py     user functions named by the file (screens, design constraints)

Examples
--------
>>> from codesign.optimizer.cli import resolve_study
>>> spec = load_study(resolve_study("double-slider"), ["stage.topt.sampling.samples=8"])
>>> spec.stage("topt").sampling.samples
8
"""
from .engine import run_study
from .preflight import check_study
from .spec import load_study, parse_study

__all__ = ["check_study", "load_study", "parse_study", "run_study"]
