"""Design optimisation on FMUs: design variables are FMU parameters, gradients
come from the sensitivity outputs the FMU carries.

  runner.py   one FMU instance reused for many simulations (fmpy)
"""
from .runner import FMURunner, SimulationError

__all__ = ["FMURunner", "SimulationError"]
