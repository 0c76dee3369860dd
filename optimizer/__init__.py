"""Design optimisation on FMUs: design variables are FMU parameters; gradients
come from the sensitivity outputs the FMU carries, else from finite
differences (any FMI 2.0 FMU).

  runner.py        one FMU instance reused for many simulations (fmpy)
  evaluation.py    cached trajectories: one simulation per design point, counted
  objectives.py    responses: costs, samples, sensitivity and variability signals, epigraph
  problem.py       declared design problems (eq. 4.1): variables, cases, scaling, gradients
  formulations.py  the thesis's problem types: P-, S-, V-, T-opt
  solve.py         scipy SLSQP / trust-constr, bad points, KKT and gradient checks
  parallel.py      map(task, items): serial, local process pool, Dask
  study/           declared studies: a TOML file runs the chain (codesign study)
  errors.py        OptimizerError and its kinds; cli.py the command line

    from optimizer import load_study, run_study
    results, wall_s, files, tables = run_study(load_study("studies/double_slider.toml"), "out")
"""
from .errors import OptimizerError, ProblemError, StageError, StudyFileError
from .problem import DesignProblem
from .runner import FMURunner, SimulationError
from .solve import solve
from .study import load_study, run_study

__all__ = ["DesignProblem", "FMURunner", "OptimizerError", "ProblemError", "SimulationError",
           "StageError", "StudyFileError", "load_study", "run_study", "solve"]
