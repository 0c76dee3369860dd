"""SymPy models of controlled mechanisms -> FMI 2.0 FMUs (Model Exchange and
Co-Simulation) with forward sensitivity states.

A model is described in Python with SymPy expressions: a `LagrangianModel`
(generalized coordinates and energies) or a `MultibodyModel` (planar rigid
bodies, joints and forces), with parameters and design variables, controller
blocks (`PDController`, `StateSpaceController`), outputs and cost integrals.
`generate_fmu` turns it into an FMU whose outputs include the sensitivities
d(y)/d(p) to every selected design variable p.  A model file defines
``VARIANTS`` (entries: functions returning a model, or `Variant`);
`load_model` builds one, and the ``generate-fmu`` command does both.

Pipeline (one module per step):
  model.py, multibody.py,     what the user describes
  controllers.py
  lagrange.py, closed_loop.py -> equations (equations.FirstOrderSystem)
  sensitivity.py              -> forward sensitivity equations
  codegen_c.py, schur_c.py    -> C code of the model
  model_description.py        -> modelDescription.xml
  build.py                    -> compiled, zipped FMU (build.generate_fmu)
  loading.py                  model files: VARIANTS, Variant, load_model
  cli.py                      the generate-fmu command
  errors.py                   GeneratorError and its kinds

The names below are the package's API; each module's ``__all__`` lists its
own.

Examples
--------
A pendulum whose length is a design variable, and its FMU:

>>> import sympy as sp
>>> from codesign.generator import LagrangianModel, generate_fmu
>>> m = LagrangianModel("pendulum", stop_time=2.0)
>>> g = m.parameter("g", 9.81, unit="m/s2")
>>> L = m.design_variable("L", 1.0, (0.5, 2.0), unit="m", positive=True)
>>> th, dth = m.coordinate("th", initial=0.3, unit="rad")
>>> m.set_kinetic_energy(L**2 * dth**2 / 2)
>>> m.set_potential_energy(-g * L * sp.cos(th))
>>> J = m.cost("J", th**2)
>>> result = generate_fmu(m, output_dir="fmu-build")          # doctest: +SKIP
>>> result.path.name, result.n_states                         # doctest: +SKIP
('pendulum.fmu', 6)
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
from .model import Coordinate, CostIntegral, LagrangianModel, Model, Output, Parameter, quintic_blend
from .multibody import Body, Joint, MultibodyModel
from .controllers import PDController, StateSpaceController
from .loading import Variant, load_model

__all__ = [
    "BuildError", "GeneratorError", "ModelDefinitionError", "ProbeError", "SelectionError",
    "LagrangianModel", "Model", "MultibodyModel", "Parameter", "quintic_blend",
    "Body", "Coordinate", "CostIntegral", "Joint", "Output",
    "PDController", "StateSpaceController", "Variant", "load_model", "generate_fmu",
]


def generate_fmu(model, sensitivities="all", output_dir="fmu-build", **kwargs):
    """Generate, compile and zip one FMU of a model (`codesign.generator.build.generate_fmu`).

    Parameters
    ----------
    model : LagrangianModel or MultibodyModel
        The model.
    sensitivities : str or list of str
        The design variables to differentiate by: ``"all"``, ``"none"``, or
        their names (a list or a comma-separated string).
    output_dir : str or pathlib.Path
        Where to write the FMU; created if missing.
    **kwargs
        ``compile``, ``extra_cflags``, ``nominals``, ``visual``, as for
        `codesign.generator.build.generate_fmu`.

    Returns
    -------
    codesign.generator.build.BuildResult
        The result; its ``path`` is the .fmu written.

    Raises
    ------
    GeneratorError
        A `ModelDefinitionError`, `SelectionError` or `BuildError` (see
        `codesign.generator.build.generate_fmu`).
    """
    from .build import generate_fmu as _generate
    return _generate(model, sensitivities=sensitivities, output_dir=output_dir, **kwargs)
