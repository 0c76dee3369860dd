"""Generation stays linear in the model (issue 17, item 6).

The sensitivity systems are the equations' Jacobian blocks applied to each
design variable's column (sensitivity.JacobianBlocks, codegen_c._BlockCode),
so the C grows with the blocks' nonzeros, not with them times the number of
design variables.  A short column loop is written out column by column, a
long one stays a loop; both must give the same numbers, bit for bit (the
same operations in the same order), and the FMU's own tests (directional
derivatives against finite differences, sensitivities against references)
see only the form the default threshold picks.
"""
import ctypes
import re

import fmpy
import numpy as np
import pytest
from fmpy.fmi2 import FMU2Model

import codesign.generator.codegen_c as codegen_c
from conftest import DOUBLE_SLIDER, ROOT
from codesign.generator.build import generate_fmu
from codesign.generator.closed_loop import build_system
from codesign.generator.loading import load_model
from codesign.generator.sensitivity import add_sensitivities, select_design_variables

CHAIN = ROOT / "fmus" / "chain.py"


def _function(c_text, name):
    match = re.search(r"\n(?:static )?\w+ (?:model_)?" + name + r"\(.*?\n}\n", c_text, re.S)
    assert match, name
    return match.group(0)


def test_sensitivity_code_grows_with_the_nonzeros_not_with_the_design_variables(monkeypatch):
    """Chain N = 4 with its 4 design variables against 1, loops kept rolled:
    the functions that carry the sensitivities grow by the few entries of
    d(equations)/d(p) only.  Expanded per design variable instead, evaluate
    grows 1.7x, directional_derivative 2.1x and constraint_velocity_sensitivity
    3x."""
    monkeypatch.setattr(codegen_c, "UNROLL_STATEMENTS", 0)
    system = build_system(load_model(CHAIN, "n4"))
    size = {}
    for selection in ("l1", "all"):
        sens = add_sensitivities(system, select_design_variables(system, selection))
        c_text = "".join(codegen_c.generate_model_sources(sens, "chain_4", "{guid}").values())
        size[selection] = {name: len(_function(c_text, name)) for name in (
            "evaluate", "directional_derivative", "constraint_position_sensitivity",
            "constraint_velocity_sensitivity")}
    for name in ("evaluate", "directional_derivative"):
        assert size["all"][name] < 1.25 * size["l1"][name], (name, size)
    for name in ("constraint_position_sensitivity", "constraint_velocity_sensitivity"):
        assert size["all"][name] < 1.5 * size["l1"][name], (name, size)


class _Instance:
    """A Model Exchange instance of an FMU, its initial state, and its
    derivatives, outputs and directional derivatives at given states."""

    def __init__(self, path):
        self.md = fmpy.read_model_description(str(path))
        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=fmpy.extract(str(path)),
                             modelIdentifier=self.md.modelExchange.modelIdentifier,
                             instanceName="perf")
        f = self.fmu
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        f.newDiscreteStates()
        f.enterContinuousTimeMode()
        self.nx = len(self.md.derivatives)
        self.state_vrs = [d.variable.derivative.valueReference for d in self.md.derivatives]
        self.der_vrs = [d.variable.valueReference for d in self.md.derivatives]
        states = set(self.state_vrs)
        self.out_vrs = [v.valueReference for v in self.md.modelVariables
                        if v.causality == "output" and v.valueReference not in states]
        # norms are not differentiable (their directional derivative is an error)
        self.dd_vrs = [v.valueReference for v in self.md.modelVariables
                       if v.causality == "output" and v.valueReference not in states
                       and not v.name.startswith("constraint_")]

    def initial_state(self):
        x = (ctypes.c_double * self.nx)()
        self.fmu.fmi2GetContinuousStates(self.fmu.component, x, self.nx)
        return np.array(x)

    def at(self, t, x, v):
        f = self.fmu
        f.setTime(t)
        f.setContinuousStates((ctypes.c_double * self.nx)(*x), self.nx)
        dx = (ctypes.c_double * self.nx)()
        f.fmi2GetDerivatives(f.component, dx, self.nx)
        return (np.array(dx), np.array(f.getReal(self.out_vrs)),
                np.array(f.getDirectionalDerivative(self.der_vrs + self.dd_vrs, self.state_vrs,
                                                    list(v))))

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.mark.parametrize("variant", ["multibody-pd"])
def test_rolled_and_written_out_column_loops_agree_bit_for_bit(tmp_path, monkeypatch, variant):
    """The double slider's multibody form (5 design variables: its loops are
    written out by default) generated a second time with every loop rolled:
    the consistent initial state (the constraint sensitivities), derivatives,
    outputs and directional derivatives at perturbed states are identical."""
    model = load_model(DOUBLE_SLIDER, variant)
    written_out = generate_fmu(model, "all", output_dir=tmp_path / "written_out")
    monkeypatch.setattr(codegen_c, "UNROLL_STATEMENTS", 0)
    rolled = generate_fmu(load_model(DOUBLE_SLIDER, variant), "all", output_dir=tmp_path / "rolled")
    a_text = (tmp_path / "written_out" / written_out.model_identifier / "sources" / "model.c").read_text()
    b_text = (tmp_path / "rolled" / rolled.model_identifier / "sources" / "model.c").read_text()
    assert "for (int j = 0;" not in _function(a_text, "evaluate")
    assert "for (int j = 0;" in _function(b_text, "evaluate")
    a, b = _Instance(written_out.path), _Instance(rolled.path)
    try:
        x0 = a.initial_state()
        assert np.array_equal(x0, b.initial_state())
        nominal = np.array([float(d.variable.derivative.nominal or 1.0) for d in a.md.derivatives])
        rng = np.random.default_rng(17)
        for t in (0.0, 0.37, 1.1):
            x = x0 + 1e-2 * nominal * rng.standard_normal(len(x0))
            v = nominal * rng.standard_normal(len(x0))
            for part, p, q in zip(("derivatives", "outputs", "directional derivatives"),
                                  a.at(t, x, v), b.at(t, x, v)):
                assert np.array_equal(p, q), (part, t, np.max(np.abs(p - q)))
    finally:
        a.close()
        b.close()
