"""SymPy models of controlled mechanisms -> FMI 2.0 FMUs (Model Exchange and
Co-Simulation) with forward sensitivity states.

Pipeline (one module per step):
  model.py / controllers.py    what the user describes
  lagrange.py, closed_loop.py  -> equations (equations.FirstOrderSystem)
  sensitivity.py               -> forward sensitivity equations
  codegen_c.py                 -> C code of the model
  model_description.py         -> modelDescription.xml
  build.py                     -> compiled, zipped FMU
  loading.py                   model files: VARIANTS, Variant
  cli.py                       generate-fmu
"""
import os as _os
import sys as _sys

# SymPy remembers its constructors' and assumptions' results in LRU caches of
# $SYMPY_CACHE_SIZE entries (default 1000), read when sympy is imported; the
# generator's three common-subexpression passes over one model's overlapping
# expressions rebuild the same terms, which a cache of 1000 has forgotten by
# then: 20000 takes a third off the maximal loader's C generation (~4 MB more
# memory).  Only where sympy is not imported yet, and only for that import.
if "sympy" not in _sys.modules and "SYMPY_CACHE_SIZE" not in _os.environ:
    _os.environ["SYMPY_CACHE_SIZE"] = "20000"
    try:
        import sympy  # noqa: F401
    finally:
        del _os.environ["SYMPY_CACHE_SIZE"]

from .errors import BuildError, GeneratorError, ModelDefinitionError, ProbeError, SelectionError
from .model import LagrangianModel, Model, Parameter, quintic_blend
from .multibody import MultibodyModel
from .controllers import PDController, StateSpaceController
from .loading import Variant

__all__ = [
    "BuildError", "GeneratorError", "ModelDefinitionError", "ProbeError", "SelectionError",
    "LagrangianModel", "Model", "MultibodyModel", "Parameter", "quintic_blend",
    "PDController", "StateSpaceController", "Variant", "generate_fmu",
]


def generate_fmu(model, sensitivities="all", output_dir="fmu-build", **kwargs):
    """Generate, compile and zip one FMU; returns the path of the .fmu."""
    from .build import generate_fmu as _generate
    return _generate(model, sensitivities=sensitivities, output_dir=output_dir, **kwargs)
