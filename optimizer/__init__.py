"""Design optimisation on FMUs: design variables are FMU parameters, gradients
come from the sensitivity outputs the FMU carries.

  runner.py        one FMU instance reused for many simulations (fmpy)
  evaluation.py    cached trajectories: one simulation per design point, counted
  objectives.py    responses: costs, samples, sensitivity and variability signals, epigraph
  problem.py       declared design problems (eq. 4.1): variables, cases, scaling, gradients
  formulations.py  the thesis's problem types: P-, S-, V-, T-opt
  solve.py         scipy SLSQP / trust-constr, bad points, KKT and gradient checks
  parallel.py      map(task, items): serial, local process pool, Dask
  studies.py       chained studies (chapter 5, double slider); plots.py, cli.py
"""
from .runner import FMURunner, SimulationError

__all__ = ["FMURunner", "SimulationError"]
