"""Model files (issue 29 items 15, 16): a module next to the file imports, and two
variants never write one FMU.

Before: ``import fourbar_geometry`` next to a model file was a
ModuleNotFoundError, and ``generate-fmu model.py --variant B`` wrote the same
``model.fmu`` as variant A, over it.
"""
import sys
import textwrap

import pytest

from codesign.generator import ModelDefinitionError
from codesign.generator.cli import main
from codesign.generator.loading import load_model, load_variants

MODEL_FILE = '''\
from codesign.generator import LagrangianModel
import {module}


def oscillator(name={name!r}):
    m = LagrangianModel(name)
    k = m.parameter("k", {module}.STIFFNESS)
    x, dx = m.coordinate("x", initial=1)
    m.set_kinetic_energy(dx**2 / 2)
    m.set_potential_energy(k * x**2 / 2)
    return m


def lazy():
    import {module}_lazy                         # imported when the variant is built
    m = oscillator({name!r} + "_lazy")
    m.parameters["k"].value = {module}_lazy.STIFFNESS
    return m


VARIANTS = {{"A": oscillator, "lazy": lazy}}
'''


def write_model(folder, stiffness, module="fourbar_geometry", name="osc"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{module}.py").write_text(f"STIFFNESS = {stiffness}\n")
    (folder / f"{module}_lazy.py").write_text(f"STIFFNESS = {stiffness + 1}\n")
    path = folder / "model.py"
    path.write_text(MODEL_FILE.format(module=module, name=name))
    return path


def test_a_model_file_imports_the_module_next_to_it_and_leaves_nothing_behind(tmp_path):
    path_before, modules_before = list(sys.path), set(sys.modules)
    first = write_model(tmp_path / "one", 4.0)
    second = write_model(tmp_path / "two", 9.0)               # a sibling of the same name
    assert load_model(first, "A").parameters["k"].value == 4.0
    assert load_model(second, "A").parameters["k"].value == 9.0     # its own, not a stale one
    assert load_model(first, "lazy").parameters["k"].value == 5.0
    assert load_model(second, "lazy").parameters["k"].value == 10.0
    assert sys.path == path_before
    left = [n for n in set(sys.modules) - modules_before
            if str(tmp_path) in str(getattr(sys.modules[n], "__file__", ""))]
    assert left == ["_codesign_model_model"]       # the model file's own module, as before


def test_a_module_imported_before_under_a_siblings_name_is_put_back(tmp_path, monkeypatch):
    elsewhere = type(sys)("fourbar_geometry")
    elsewhere.STIFFNESS = -1.0
    monkeypatch.setitem(sys.modules, "fourbar_geometry", elsewhere)
    path = write_model(tmp_path / "one", 4.0)
    assert load_model(path, "A").parameters["k"].value == 4.0    # the sibling, as python file.py
    assert sys.modules["fourbar_geometry"] is elsewhere
    assert "A" in load_variants(path) and sys.modules["fourbar_geometry"] is elsewhere


def test_two_variants_that_build_one_model_name_are_refused(tmp_path, capsys):
    path = tmp_path / "model.py"
    path.write_text(textwrap.dedent('''\
        from codesign.generator import LagrangianModel

        def variant(stiffness):
            m = LagrangianModel("model")
            k = m.parameter("k", stiffness)
            x, dx = m.coordinate("x", initial=1)
            m.set_kinetic_energy(dx**2 / 2)
            m.set_potential_energy(k * x**2 / 2)
            return m

        def broken():
            raise RuntimeError("not this one")

        VARIANTS = {"A": lambda: variant(1.0), "B": lambda: variant(2.0), "C": broken}
        '''))
    with pytest.raises(ModelDefinitionError) as error:
        load_model(path, "B")
    assert str(error.value) == (
        f"variants 'B' and 'A' of {path} both build a model named 'model': the FMU is named "
        f"after its model (model.fmu), so one would overwrite the other; give each variant's "
        f"model its own name (the shipped models use <file>_<variant>, such as model_B)")
    out = tmp_path / "fmu"
    assert main([str(path), "--variant", "B", "--output-dir", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("generate-fmu: error: variants 'B' and 'A' of ") and err.count("\n") == 1
    assert not out.exists()


def test_variants_with_their_own_names_load_and_a_failing_other_variant_is_not_reported(tmp_path):
    path = tmp_path / "model.py"
    path.write_text(textwrap.dedent('''\
        from codesign.generator import LagrangianModel

        def variant(name):
            m = LagrangianModel(name)
            x, dx = m.coordinate("x", initial=1)
            m.set_kinetic_energy(dx**2 / 2)
            return m

        def broken():
            raise RuntimeError("not this one")

        VARIANTS = {"A": lambda: variant("model_A"), "B": lambda: variant("model_B"),
                    "C": broken}
        '''))
    assert load_model(path, "B").name == "model_B"
    with pytest.raises(ModelDefinitionError, match="variant 'C' of .*RuntimeError: not this one"):
        load_model(path, "C")
