"""Controller blocks: structure options give the transfer functions they claim."""
import pytest
import sympy as sp

from codesign.generator import ModelDefinitionError, StateSpaceController

s = sp.Symbol("s")


def transfer_function(ctrl):
    n = ctrl.A.shape[0]
    return sp.simplify(ctrl.C * (s * sp.eye(n) - ctrl.A).inv() * ctrl.B + ctrl.D)


def test_controllable_and_observable_forms_share_the_transfer_function():
    a1, a2, a3, c1, c2, c3, d, e = sp.symbols("a1 a2 a3 c1 c2 c3 d e")
    kw = dict(input=e, denominator=[a1, a2, a3], numerator=[c1, c2, c3], feedthrough=d)
    expected = (c3 * s**2 + c2 * s + c1) / (s**3 + a3 * s**2 + a2 * s + a1) + d
    for ctrl in (StateSpaceController.controllable_canonical("xc", **kw),
                 StateSpaceController.observable_canonical("xo", **kw)):
        assert sp.simplify(transfer_function(ctrl)[0] - expected) == 0
        assert len(ctrl.states) == 3
    assert StateSpaceController.observable_canonical("xo", **kw).structure == "observable"


def test_mimo_full_controller_shapes_and_outputs():
    y1, y2 = sp.symbols("y1 y2")
    ctrl = StateSpaceController("k", inputs=[y1, y2], A=[[-1, 0], [0, -2]], B=[[1, 0], [0, 1]],
                                C=[[1, 1], [0, 1], [2, 0]], D=[[0, 1], [0, 0], [0, 0]])
    assert len(ctrl.outputs) == 3 and len(ctrl.states) == 2
    x1, x2 = (st.symbol for st in ctrl.states)
    assert sp.simplify(ctrl.outputs[0] - (x1 + x2 + y2)) == 0
    assert sp.simplify(ctrl.states[1].derivative - (-2 * x2 + y2)) == 0
    with pytest.raises(ModelDefinitionError, match="has 3 outputs"):
        ctrl.output


def test_structure_options_are_checked():
    y = sp.Symbol("y")
    with pytest.raises(ModelDefinitionError, match="strictly proper controller needs Dc = 0"):
        StateSpaceController("k", inputs=[y], A=[[-1]], B=[[1]], C=[[1]], D=[[2]],
                             structure="strictly-proper")
    with pytest.raises(ModelDefinitionError, match="structure 'diagonal' is unknown"):
        StateSpaceController("k", inputs=[y], A=[[-1]], B=[[1]], C=[[1]], structure="diagonal")
    with pytest.raises(ModelDefinitionError, match="Bc must be 2x1"):
        StateSpaceController("k", inputs=[y], A=[[0, 1], [-1, -1]], B=[[1, 0]], C=[[1, 0]])
