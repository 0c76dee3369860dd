"""Design optimisation on FMUs: design variables are FMU parameters; gradients
come from the sensitivity outputs the FMU carries, else from finite
differences (any FMI 2.0 FMU).

  runner.py        one FMU instance reused for many simulations (fmpy)
  evaluation.py    cached trajectories: one simulation per design point, counted
  objectives.py    responses: costs, samples, sensitivity and variability signals, epigraph
  problem.py       declared design problems (eq. 4.1): variables, cases, scaling, gradients
  formulations.py  the thesis's problem types: P-, S-, V-, T-opt
  solve.py         SLSQP / trust-constr / IPOPT, bad points, restarts, gradient checks
  termination.py   how a solve ended: accuracy probe, KKT residual, status
  parallel.py      map(task, items): serial, local process pool, Dask
  check.py         an FMU's sensitivity outputs against its own finite differences
  study/           declared studies: a TOML file runs the chain (codesign study)
  errors.py        OptimizerError and its kinds; cli.py the command line

    from codesign.optimizer import load_study, run_study
    results, wall_s, files, tables = run_study(load_study("studies/double_slider.toml"), "out")

The names below are the package's API; each module's ``__all__`` lists its
own.  Every ``DesignProblem.add_*`` method returns the problem, so that
declarations chain.

Examples
--------
Generate the double slider's FMU (a few seconds), simulate it, and optimise
two of its design variables:

>>> from codesign.generator.build import generate_fmu
>>> from codesign.generator.loading import load_model
>>> built = generate_fmu(load_model("double_slider", "lagrange-pd"),
...                      output_dir="results/fmu")          # doctest: +SKIP
>>> fmu_path = built.path                                   # doctest: +SKIP
>>> with FMURunner(fmu_path, path="auto") as runner:
...     res = runner.simulate({"L": 1.2}, outputs=["J", "d(J)/d(L)"])
>>> f"J = {res['J'][-1]:.4f}, dJ/dL = {res['d(J)/d(L)'][-1]:.4f}"
'J = 0.0871, dJ/dL = 0.4433'
>>> problem = (DesignProblem(fmu_path, name="popt")
...            .add_design_var("L").add_design_var("c")
...            .add_objective("J", FinalValue("J")))
>>> result = solve(problem, {"L": 1.0, "c": 10.0})
>>> result.status, f"{result.objective:.4g}", round(result.design["L"], 9)
('converged', '5.122e-05', 0.25)
>>> problem.close()
"""
from .check import check_sensitivities
from .errors import OptimizerError, ProblemError, StageError, StudyFileError
from .evaluation import Evaluator, Trajectory
from .formulations import (sensitivity_problem, tolerance_problem, tracking_problem,
                           variability_problem)
from .objectives import (DesignFunction, Epigraph, FinalValue, Integral, Linear, Samples,
                         SensitivitySamples, Signal, Square, SquaredError, Variability,
                         variability)
from .parallel import DaskMap, ProcessMap, SerialMap, make_map
from .problem import DesignProblem, ScreenedDesign
from .runner import (FMUFileError, FMURunner, InitializationError, InvalidSettingError,
                     ModelEvaluationError, SimulationBudgetError, SimulationError,
                     StepLimitError, StepSizeError, StiffnessError)
from .solve import OptimizationResult, check_gradients, solve
from .termination import kkt
from .study import load_study, parse_study, run_study

__all__ = [
    # simulating an FMU
    "FMURunner", "SimulationError", "SimulationBudgetError", "StepLimitError",
    "StiffnessError", "StepSizeError", "ModelEvaluationError", "InitializationError",
    "InvalidSettingError", "FMUFileError",
    "Evaluator", "Trajectory", "check_sensitivities",
    # responses and integrands
    "FinalValue", "Samples", "SensitivitySamples", "Integral", "Variability", "Epigraph",
    "Linear", "DesignFunction", "Signal", "Square", "SquaredError", "variability",
    # problems and solving them
    "DesignProblem", "ScreenedDesign", "tracking_problem", "sensitivity_problem",
    "variability_problem", "tolerance_problem", "solve", "OptimizationResult", "kkt",
    "check_gradients",
    # parallel maps
    "SerialMap", "ProcessMap", "DaskMap", "make_map",
    # studies
    "load_study", "parse_study", "run_study",
    # errors
    "OptimizerError", "ProblemError", "StageError", "StudyFileError",
]
