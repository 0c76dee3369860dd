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
from .errors import BuildError, GeneratorError, ModelDefinitionError, ProbeError, SelectionError
from .model import Coordinate, CostIntegral, LagrangianModel, Model, Output, Parameter, quintic_blend
from .multibody import Body, Joint, MultibodyModel
from .controllers import PDController, StateSpaceController
from .loading import Variant

__all__ = [
    "BuildError", "GeneratorError", "ModelDefinitionError", "ProbeError", "SelectionError",
    "LagrangianModel", "Model", "MultibodyModel", "Parameter", "quintic_blend",
    "Body", "Coordinate", "CostIntegral", "Joint", "Output",
    "PDController", "StateSpaceController", "Variant", "generate_fmu",
]


def generate_fmu(model, sensitivities="all", output_dir="fmu-build", **kwargs):
    """Generate, compile and zip one FMU; returns the path of the .fmu."""
    from .build import generate_fmu as _generate
    return _generate(model, sensitivities=sensitivities, output_dir=output_dir, **kwargs)
