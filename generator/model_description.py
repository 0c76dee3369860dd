"""modelDescription.xml of a generated FMU (FMI 2.0, Model Exchange and
Co-Simulation with the same model identifier).

Variables are listed in value-reference order (runtime/model_interface.h):
parameters, states, derivatives, computed outputs, then the Co-Simulation
runtime's solver parameters and statistics (runtime/fmi2_instance.h,
FMI2_CS_VARIABLES; they belong to the runtime, not to the model).  ModelStructure is
computed from the expressions themselves: an unknown depends on exactly the
states whose symbols reach it, directly or through the solved unknowns z
(every entry of z depends on everything in A and b, since it comes from a
linear solve).  Initial unknowns depend on the parameters that reach them
through the initial state.
"""
from __future__ import annotations

__all__ = ["write_model_description", "DeclaredVariable", "declared_variables"]

from dataclasses import dataclass
from typing import Optional
from xml.sax.saxutils import quoteattr

import sympy as sp

from . import units as unitlib
from .errors import ModelDefinitionError
from .names import forbidden_character
from .sensitivity import SensitivitySystem, sensitivity_name

GENERATION_TOOL = "codesign-fmi"
LOG_CATEGORIES = [
    ("logStatusError", "errors (always reported)"),
    ("logStatusWarning", "warnings"),
    ("logSingularLinearSystems", "singular mass or KKT matrices"),
    ("logNonlinearSystems", "Newton iterations of the initial assembly"),
    ("logCalls", "every FMI call"),
    ("logAll", "everything"),
]


def _num(v):
    return repr(float(v))


# The Co-Simulation runtime variables, in the order of FMI2_CS_VARIABLES in
# runtime/fmi2_instance.h (tests/runtime/test_cosimulation.py checks that they agree):
# (name, type, causality, start or None, description).  "tolerance" is the
# DefaultExperiment tolerance.
CS_SOLVER_TYPE = "CoSimulationSolver"
CS_SOLVER_ITEMS = [
    ("DormandPrince", 1, "explicit Runge-Kutta Dormand-Prince 5(4), FSAL, PI step-size control"),
    ("Rosenbrock", 2, "linearly implicit Rosenbrock-W method ROS34PW2 (order 3(2), L-stable) "
                      "with the exact state Jacobian, for stiff cases"),
    ("DOP853", 3, "explicit Runge-Kutta DOP853 of Hairer (order 8, error estimators of "
                  "orders 5 and 3, dense output of order 7), for tight tolerances"),
    ("Adams", 4, "Adams-Bashforth-Moulton PECE of variable order 1-12 and variable step "
                 "(Shampine-Gordon), two right-hand sides per step and its own interpolant: "
                 "the fewest right-hand sides on small non-stiff models"),
]
# cs_failure: why the last fmi2DoStep failed (CS_FAILURE_* of runtime/fmi2_instance.h)
CS_FAILURE_TYPE = "CoSimulationFailure"
CS_FAILURE_ITEMS = [
    ("none", 0, "the last fmi2DoStep did not fail"),
    ("step_limit", 1, "cs_max_steps internal steps did not reach the communication point, "
                      "and the steps were not stability-limited"),
    ("stiff", 2, "cs_max_steps internal steps did not reach the communication point: the "
                 "explicit method's steps were limited by its stability (stiffness detected)"),
    ("step_size", 3, "the internal step size fell below rounding"),
    ("budget", 4, "the run's budget (cs_max_total_steps or cs_max_wall_time) is spent"),
    ("model", 5, "the model could not be evaluated (see the log)"),
    ("solver", 6, "the solver failed: a Jacobian or a stage that is not finite, a singular "
                  "matrix"),
]
ENUMERATION_TYPES = {"cs_solver": CS_SOLVER_TYPE, "cs_failure": CS_FAILURE_TYPE}
# the smallest value of an Integer setting (the runtime refuses anything below it)
INTEGER_MINIMA = {"cs_max_steps": 1, "cs_max_total_steps": 0}
CS_VARIABLES = [
    ("cs_rtol", "Real", "parameter", "tolerance",
     "Co-Simulation only: relative tolerance of the embedded solver (default: the "
     "fmi2SetupExperiment tolerance if given, else the DefaultExperiment tolerance)"),
    ("cs_atol_scale", "Real", "parameter", 1.0,
     "Co-Simulation only: absolute tolerance of a state = cs_rtol * cs_atol_scale * its nominal"),
    ("cs_max_step", "Real", "parameter", 0.0,
     "Co-Simulation only: largest internal step size (0: no limit)"),
    ("cs_initial_step", "Real", "parameter", 0.0,
     "Co-Simulation only: first internal step size (0: estimated)"),
    ("cs_solver", "Enumeration", "parameter", 1,
     "Co-Simulation only: embedded solver (1 DormandPrince, 2 Rosenbrock, 3 DOP853, 4 Adams)"),
    ("cs_max_steps", "Integer", "parameter", 100000,
     "Co-Simulation only: largest number of internal steps per fmi2DoStep (then an error)"),
    ("cs_sensitivity_error_control", "Boolean", "parameter", True,
     "Co-Simulation only: sensitivity states take part in the solver's error norm"),
    ("cs_interpolate", "Boolean", "parameter", True,
     "Co-Simulation only: internal steps go past communication points (never past the "
     "stop time) and the states there are interpolated (dense output); false: every "
     "communication point ends an internal step"),
    ("cs_sensitivity_coupling", "Boolean", "parameter", True,
     "Co-Simulation, Rosenbrock only: the stage equations include how the sensitivities' "
     "derivatives depend on the states (one directional derivative per stage; the "
     "sensitivities are 2-6x more accurate at the same steps); false: block-diagonal W"),
    ("cs_max_total_steps", "Integer", "parameter", 0,
     "Co-Simulation only: the run's budget, the largest number of internal step attempts "
     "since initialization over all fmi2DoStep calls (0: no limit); when it is exhausted "
     "fmi2DoStep fails with a message naming it"),
    ("cs_max_wall_time", "Real", "parameter", 0.0,
     "Co-Simulation only: the run's budget, the largest wall time in seconds spent in "
     "fmi2DoStep since initialization (0: no limit); when it is exhausted fmi2DoStep "
     "fails with a message naming it"),
    ("cs_steps", "Integer", "local", None,
     "Co-Simulation statistics: accepted internal steps since initialization"),
    ("cs_rejected_steps", "Integer", "local", None,
     "Co-Simulation statistics: rejected internal steps since initialization"),
    ("cs_rhs_evaluations", "Integer", "local", None,
     "Co-Simulation statistics: evaluations of the right-hand side (all states)"),
    ("cs_jacobian_evaluations", "Integer", "local", None,
     "Co-Simulation statistics: evaluations of the state Jacobian (Rosenbrock)"),
    ("cs_lu_decompositions", "Integer", "local", None,
     "Co-Simulation statistics: LU factorizations of I - gamma h J (Rosenbrock)"),
    ("cs_stability_limited_steps", "Integer", "local", None,
     "Co-Simulation statistics: accepted steps of the explicit method limited by its "
     "stability (h |lambda| at the stability boundary), since initialization"),
    ("cs_failure", "Enumeration", "local", None,
     "Co-Simulation only: why the last fmi2DoStep failed (0 none, 1 step_limit, 2 stiff, "
     "3 step_size, 4 budget, 5 model, 6 solver)"),
    ("cs_stiff", "Boolean", "local", None,
     "Co-Simulation only: the explicit method detected stiffness: its last steps, or most "
     "of its steps since initialization, were limited by its stability, not by the "
     "tolerance (h |lambda| at the stability boundary)"),
]


def _cs_variables_xml(first_vr, tolerance):
    out = []
    for k, (name, typ, causality, start, desc) in enumerate(CS_VARIABLES):
        if start == "tolerance":
            start = tolerance
        if causality == "parameter":
            head = 'causality="parameter" variability="fixed" initial="exact"'
            if typ == "Boolean":
                value = f' start="{"true" if start else "false"}"'
            elif typ == "Real":
                value = f" start={quoteattr(_num(start))}"
            else:
                value = f' start="{int(start)}"'
                if name in INTEGER_MINIMA:       # so that any importer can check the range
                    value = f' min="{INTEGER_MINIMA[name]}"' + value
        else:
            head = 'causality="local" variability="discrete" initial="calculated"'
            value = ""
        if typ == "Enumeration":
            value = f' declaredType="{ENUMERATION_TYPES[name]}"' + value
        if typ == "Real" and name in ("cs_max_step", "cs_initial_step", "cs_max_wall_time"):
            value = ' unit="s"' + value
        out.append(f'    <ScalarVariable name={quoteattr(name)} valueReference="{first_vr + k}" '
                   f'description={quoteattr(desc)} {head}>\n'
                   f'      <{typ}{value}/>\n    </ScalarVariable>')
    return out


@dataclass(frozen=True)
class DeclaredVariable:
    """One variable of a generated FMU's modelDescription.xml, known before generating it.

    The attributes are those of fmpy's ``ScalarVariable`` that a caller
    checks names and bounds against, so that a planned FMU and a read one
    are used alike.

    Parameters
    ----------
    name : str
        The variable's name.
    causality : str
        ``parameter``, ``output`` or ``local``.
    type : str
        ``Real``, ``Integer``, ``Boolean`` or ``Enumeration``.
    start, min, max, nominal : float, optional
        A parameter's start value, and a design variable's min, max and
        nominal (None where the XML gives none; states and outputs: None).
    """
    name: str
    causality: str
    type: str = "Real"
    start: Optional[float] = None
    min: Optional[float] = None
    max: Optional[float] = None
    nominal: Optional[float] = None


def declared_variables(system, design_variables, *, co_simulation=True) -> list:
    """The variables the FMU of a system will declare, without deriving its sensitivities.

    The names, in value-reference order, that `write_model_description`
    writes for ``add_sensitivities(system, design_variables)``: the
    parameters, the FMU states (for the minimal form only the independent
    coordinates; then ``d(x)/d(p)`` of each for every selected p), their
    ``der(...)``, the outputs (then ``d(y)/d(p)`` of every differentiated
    output), and the Co-Simulation runtime's variables.  It costs the
    equations (`codesign.generator.closed_loop.build_system`) only: no sensitivity
    equations, no C, no compilation.

    Parameters
    ----------
    system : codesign.generator.equations.FirstOrderSystem
        The model's equations (`codesign.generator.closed_loop.build_system`).
    design_variables : list of codesign.generator.model.Parameter
        The selected design variables
        (`codesign.generator.sensitivity.select_design_variables`).
    co_simulation : bool, optional
        Include the Co-Simulation runtime's variables (default True, as
        every generated FMU has them).

    Returns
    -------
    list of DeclaredVariable

    Examples
    --------
    >>> from codesign.generator import LagrangianModel
    >>> from codesign.generator.closed_loop import build_system
    >>> from codesign.generator.sensitivity import select_design_variables
    >>> m = LagrangianModel("oscillator")
    >>> k = m.design_variable("k", 4.0, (1.0, 10.0))
    >>> x, dx = m.coordinate("x", initial=1)
    >>> m.set_kinetic_energy(dx**2 / 2)
    >>> m.set_potential_energy(k * x**2 / 2)
    >>> system = build_system(m)
    >>> names = [v.name for v in declared_variables(system, select_design_variables(system, "all"),
    ...                                             co_simulation=False)]
    >>> names
    ['k', 'x', 'dx', 'd(x)/d(k)', 'd(dx)/d(k)', 'der(x)', 'der(dx)', 'der(d(x)/d(k))', 'der(d(dx)/d(k))']
    """
    out = []
    for p in system.parameters:
        design = p.is_design_variable
        out.append(DeclaredVariable(
            p.name, "parameter", "Real", float(p.value),
            float(p.bounds[0]) if design else None, float(p.bounds[1]) if design else None,
            float(p.scale) if design else None))
    kept = [system.states[i] for i in system.kept_model_states()]
    # the order of SensitivitySystem.fmu_states: the kept states, then per design variable
    # the sensitivities of the same states (always outputs, as add_sensitivities makes them)
    states = [(s.name, s.is_output) for s in kept]
    states += [(sensitivity_name(s.name, p.name), True) for p in design_variables for s in kept]
    out += [DeclaredVariable(n, "output" if is_output else "local") for n, is_output in states]
    out += [DeclaredVariable(f"der({n})", "local") for n, _ in states]
    out += [DeclaredVariable(o.name, "output") for o in system.outputs]
    differentiated = [o for o in system.outputs if o.differentiate]
    out += [DeclaredVariable(sensitivity_name(o.name, p.name), "output")
            for p in design_variables for o in differentiated]
    if co_simulation:
        for name, typ, causality, start, _ in CS_VARIABLES:
            if causality == "parameter":
                start = float(system.tolerance if start == "tolerance" else start)
            out.append(DeclaredVariable(name, causality, typ,
                                        start if causality == "parameter" else None,
                                        min=INTEGER_MINIMA.get(name)))
    return out


class _Dependencies:
    """Which states and parameters each expression depends on."""

    def __init__(self, sens: SensitivitySystem):
        base = sens.base
        # FMU state index of each state symbol; in the minimal form the dependent
        # coordinates (and their sensitivities) are not FMU states: they follow from
        # all the FMU states through the constraints (conservatively: depend on all)
        kept = sens.kept
        self.state_index = {sens.states[k].symbol: i for i, k in enumerate(kept)}
        self.param_index = {p.symbol: i for i, p in enumerate(base.parameters)}
        every_state = {sens.states[k].symbol for k in kept}
        init_params = [self._params(s.initial) for s in sens.states]
        if base.constraints is not None:
            # the initial state is assembled: it depends on the parameters of Phi and
            # of every initial guess, not only on its own guess
            assembled = set()
            for e in list(base.constraints.phi) + [s.initial for s in sens.states]:
                assembled |= self._params(e)
            n = len(base.constraints.coordinates)
            nb = len(base.states)
            for b in range(len(sens.design_variables) + 1):
                for i in range(2 * n):
                    init_params[b * nb + i] = set(assembled)
        self.init_params = [init_params[k] for k in kept]
        system_symbols = set()
        for e in list(base.system_matrix) + list(base.system_rhs):
            system_symbols |= e.free_symbols
        self.expand = {z: system_symbols for z in base.unknowns}
        for j, dz in enumerate(sens.unknown_sensitivities):
            rhs_symbols = set(system_symbols)
            for e in sens.unknown_sensitivity_rhs[j]:
                rhs_symbols |= e.free_symbols
            rhs_symbols -= set(base.unknowns)
            for d in dz:
                self.expand[d] = rhs_symbols | system_symbols
        non_kept = {st.symbol for st in sens.states if st.symbol not in self.state_index}
        for sym in non_kept:
            self.expand[sym] = every_state
        # z and dz reach every FMU state through a dependent coordinate
        for key, syms in list(self.expand.items()):
            if syms is not every_state and syms & non_kept:
                self.expand[key] = syms | every_state

    def _params(self, expr):
        return {self.param_index[s] for s in sp.sympify(expr).free_symbols if s in self.param_index}

    def symbols(self, expr):
        out = set()
        for s in sp.sympify(expr).free_symbols:
            out |= self.expand.get(s, {s})
        return out

    def states(self, expr):
        return sorted({self.state_index[s] for s in self.symbols(expr) if s in self.state_index})

    def initial_params(self, expr):
        syms = self.symbols(expr)
        params = {self.param_index[s] for s in syms if s in self.param_index}
        for s in syms:
            if s in self.state_index:
                params |= self.init_params[self.state_index[s]]
        return sorted(params)


def _vendor_annotations(base, parameters, non_smooth_times, visual_file=None):
    """This tool's annotations, in one <Experiment> element (FMI 2.0 allows one element
    per <Tool>): the parameter the stop time is (e.g. tf), so that an importer that
    knows it (FMURunner) stops where that parameter says; and the model's non-smooth
    times, as expressions of parameters (SymPy's printing: names, numbers,
    + - * / **, the functions of NON_SMOOTH_TIME_FUNCTIONS) with their values at the
    start values, so that a tool (codesign check) evaluates them at any design
    without Python or SymPy; and the visual description's file in resources/
    (docs/fmu.md), inside the same element since the schema allows one."""
    lines = []
    if base.stop_time_parameter:
        lines.append(f'        <StopTime parameter={quoteattr(base.stop_time_parameter)}/>')
    if non_smooth_times:
        values = {p.symbol: p.value for p in parameters}
        lines.append("        <NonSmoothTimes>")
        for n in non_smooth_times:
            value = float(n.expr.xreplace(values))
            lines.append(f'          <Time expression={quoteattr(sp.sstr(n.expr, full_prec=True))} '
                         f'value={quoteattr(_num(value))} '
                         f'description={quoteattr(n.description)}/>')
        lines.append("        </NonSmoothTimes>")
    if visual_file:
        from .visual import FORMAT, VERSION
        lines.append(f'        <Visual file={quoteattr(visual_file)} format={quoteattr(FORMAT)} '
                     f'version="{VERSION}"/>')
    if not lines:
        return ""
    return (f'  <VendorAnnotations>\n    <Tool name={quoteattr(GENERATION_TOOL)}>\n'
            f'      <Experiment>\n' + "\n".join(lines) + '\n      </Experiment>\n'
            f'    </Tool>\n  </VendorAnnotations>\n')


def write_model_description(sens: SensitivitySystem, model_identifier: str, guid: str,
                            source_files, version: str, *, co_simulation=True,
                            directional_derivatives=True, non_smooth_times=(),
                            visual_file=None) -> str:
    """The modelDescription.xml of a generated FMU, as text.

    Parameters
    ----------
    sens : SensitivitySystem
        The model's equations with their sensitivities.
    model_identifier : str
        The FMU's model identifier (its binary's name).
    guid : str
        The FMU's GUID.
    source_files : list of str
        The C files listed under <SourceFiles>.
    version : str
        The generator's version, written as the generation tool's.
    co_simulation : bool
        Also declare <CoSimulation> and the runtime's solver variables (the
        binary is built with fmi2_co_simulation.c).
    directional_derivatives : bool
        Declare that the model provides directional derivatives (the
        generated code does).
    non_smooth_times : sequence of codesign.generator.model.NonSmoothTime
        The model's non-smooth times (``model.non_smooth_times``), listed in
        the vendor annotation.
    visual_file : str, optional
        The visual description's file in ``resources/``, named in the vendor
        annotation (``<Visual file=... format="codesign-visual" version="1"/>``).

    Returns
    -------
    str
        The XML document.
    """
    base = sens.base
    nP, nX, nY = len(base.parameters), len(sens.fmu_states), len(sens.outputs)
    deps = _Dependencies(sens)
    units: dict[str, dict] = {}

    def unit_attr(unit, display=None):
        name = unitlib.normalize(unit)
        if name is None:
            return ""
        factor, exps = unitlib.parse(name)
        entry = units.setdefault(name, {"factor": factor, "exps": exps, "display": set()})
        attr = f" unit={quoteattr(name)}"
        if display:
            entry["display"].add(display)
            attr += f" displayUnit={quoteattr(display)}"
        return attr

    variables = []   # (xml text); index = position + 1
    vr = 0
    for p in base.parameters:
        attrs = unit_attr(p.unit, p.display_unit)
        attrs += f" start={quoteattr(_num(p.value))}"
        if p.is_design_variable:
            attrs += (f" min={quoteattr(_num(p.bounds[0]))} max={quoteattr(_num(p.bounds[1]))}"
                      f" nominal={quoteattr(_num(p.scale))}")
        desc = p.description + (" (design variable)" if p.is_design_variable else "")
        variables.append(
            f'    <ScalarVariable name={quoteattr(p.name)} valueReference="{vr}" '
            f'description={quoteattr(desc)} causality="parameter" variability="fixed" '
            f'initial="exact">\n      <Real{attrs}/>\n    </ScalarVariable>')
        vr += 1
    state_index0 = len(variables) + 1
    for s in sens.fmu_states:
        causality = "output" if s.is_output else "local"
        variables.append(
            f'    <ScalarVariable name={quoteattr(s.name)} valueReference="{vr}" '
            f'description={quoteattr(s.description)} causality="{causality}" '
            f'variability="continuous" initial="calculated">\n'
            f'      <Real{unit_attr(s.unit)} nominal={quoteattr(_num(s.nominal))}/>\n'
            f'    </ScalarVariable>')
        vr += 1
    deriv_index0 = len(variables) + 1
    for i, s in enumerate(sens.fmu_states):
        du = None if s.unit is None else f"({s.unit})/(s)"
        variables.append(
            f'    <ScalarVariable name={quoteattr("der(" + s.name + ")")} valueReference="{vr}" '
            f'description={quoteattr("time derivative of " + s.name)} causality="local" '
            f'variability="continuous" initial="calculated">\n'
            f'      <Real{unit_attr(du)} derivative="{state_index0 + i}"/>\n'
            f'    </ScalarVariable>')
        vr += 1
    output_index0 = len(variables) + 1
    for o in sens.outputs:
        nominal = "" if o.nominal is None else f" nominal={quoteattr(_num(o.nominal))}"
        variables.append(
            f'    <ScalarVariable name={quoteattr(o.name)} valueReference="{vr}" '
            f'description={quoteattr(o.description)} causality="output" '
            f'variability="continuous" initial="calculated">\n'
            f'      <Real{unit_attr(o.unit)}{nominal}/>\n    </ScalarVariable>')
        vr += 1
    if co_simulation:
        if "s" not in units:      # cs_max_step, cs_initial_step
            unit_attr("s")
        variables.extend(_cs_variables_xml(vr, base.tolerance))

    def dep_attr(indices):
        return f' dependencies="{" ".join(str(i) for i in indices)}"'

    def state_deps(expr):
        return [state_index0 + i for i in deps.states(expr)]

    def init_deps(expr):
        return [1 + i for i in deps.initial_params(expr)]

    outputs_xml, derivs_xml, init_xml = [], [], []
    for i, s in enumerate(sens.fmu_states):
        if s.is_output:
            outputs_xml.append(f'      <Unknown index="{state_index0 + i}"{dep_attr([state_index0 + i])}/>')
    for i, o in enumerate(sens.outputs):
        outputs_xml.append(f'      <Unknown index="{output_index0 + i}"{dep_attr(state_deps(o.expr))}/>')
    for i, s in enumerate(sens.fmu_states):
        derivs_xml.append(f'      <Unknown index="{deriv_index0 + i}"{dep_attr(state_deps(s.derivative))}/>')
    # InitialUnknowns in index order: states, derivatives, outputs
    for i, s in enumerate(sens.fmu_states):
        init_xml.append(f'      <Unknown index="{state_index0 + i}"'
                        f'{dep_attr([1 + k for k in sorted(deps.init_params[i])])}/>')
    for i, s in enumerate(sens.fmu_states):
        init_xml.append(f'      <Unknown index="{deriv_index0 + i}"{dep_attr(init_deps(s.derivative))}/>')
    for i, o in enumerate(sens.outputs):
        init_xml.append(f'      <Unknown index="{output_index0 + i}"{dep_attr(init_deps(o.expr))}/>')

    unit_xml = []
    for name in sorted(units):
        u = units[name]
        base_attrs = "".join(f' {k}="{v}"' for k, v in sorted(u["exps"].items(), key=lambda kv: unitlib.BASE.index(kv[0])))
        if u["factor"] != 1.0:
            base_attrs += f' factor="{_num(u["factor"])}"'
        inner = f"      <BaseUnit{base_attrs}/>\n"
        for d in sorted(u["display"]):
            dfactor, _ = unitlib.parse(d)
            inner += f'      <DisplayUnit name={quoteattr(d)} factor="{_num(u["factor"] / dfactor)}"/>\n'
        unit_xml.append(f"    <Unit name={quoteattr(name)}>\n{inner}    </Unit>")

    files = "\n".join(f'        <File name={quoteattr(f)}/>' for f in source_files)
    cats = "\n".join(f'    <Category name="{n}" description={quoteattr(d)}/>' for n, d in LOG_CATEGORIES)
    stop = base.stop_time
    unit_block = ("  <UnitDefinitions>\n" + "\n".join(unit_xml) + "\n  </UnitDefinitions>\n"
                  if unit_xml else "")
    outputs_block = ("    <Outputs>\n" + "\n".join(outputs_xml) + "\n    </Outputs>\n"
                     if outputs_xml else "")
    dd = "true" if directional_derivatives else "false"
    source_block = f"""    <SourceFiles>
{files}
    </SourceFiles>"""
    cs_block = ""
    type_block = ""
    if co_simulation:
        cs_block = f"""
  <CoSimulation
    modelIdentifier={quoteattr(model_identifier)}
    needsExecutionTool="false"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false"
    maxOutputDerivativeOrder="0"
    canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="{dd}">
{source_block}
  </CoSimulation>"""
        def items(entries):
            return "\n".join(f'        <Item name="{n}" value="{v}" description={quoteattr(d)}/>'
                             for n, v, d in entries)
        type_block = f"""  <TypeDefinitions>
    <SimpleType name="{CS_SOLVER_TYPE}" description="embedded solver of fmi2DoStep">
      <Enumeration>
{items(CS_SOLVER_ITEMS)}
      </Enumeration>
    </SimpleType>
    <SimpleType name="{CS_FAILURE_TYPE}" description="why the last fmi2DoStep failed">
      <Enumeration>
{items(CS_FAILURE_ITEMS)}
      </Enumeration>
    </SimpleType>
  </TypeDefinitions>
"""
    xml = f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName={quoteattr(base.name)}
  guid={quoteattr(guid)}
  description={quoteattr(base.description)}
  generationTool={quoteattr(GENERATION_TOOL + " " + version)}
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <ModelExchange
    modelIdentifier={quoteattr(model_identifier)}
    completedIntegratorStepNotNeeded="{'true' if base.constraints is None or (not sens.is_reduced and not len(base.constraints.phi)) else 'false'}"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="{dd}">
{source_block}
  </ModelExchange>{cs_block}
{unit_block}{type_block}  <LogCategories>
{cats}
  </LogCategories>
  <DefaultExperiment startTime={quoteattr(_num(base.start_time))} stopTime={quoteattr(_num(stop))} tolerance={quoteattr(_num(base.tolerance))}/>
{_vendor_annotations(base, base.parameters, non_smooth_times, visual_file)}  <ModelVariables>
{chr(10).join(variables)}
  </ModelVariables>
  <ModelStructure>
{outputs_block}    <Derivatives>
{chr(10).join(derivs_xml)}
    </Derivatives>
    <InitialUnknowns>
{chr(10).join(init_xml)}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""
    _check_characters(xml, base.name)
    return xml


def _check_characters(xml, model_name):
    """Every text was checked where it entered the model (names.check_text); a text
    changed afterwards (a record's description set by hand) is caught here, before
    an FMU that no tool can read is written: XML 1.0 cannot carry control
    characters, escaped or not."""
    for line in xml.splitlines():
        found = forbidden_character(line)
        if found is not None:
            char, _ = found
            text = line.strip()
            raise ModelDefinitionError(
                f"model {model_name!r}: modelDescription.xml would contain the control "
                f"character {char!r}, which XML cannot carry, in {text[:120]!r}; remove it "
                f"from the model's names and texts")
