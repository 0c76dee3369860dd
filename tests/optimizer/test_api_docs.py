"""The public API of the generator and of the optimizer is documented, and its examples run.

- Every public module, class, function, method and property of `generator/`
  and `optimizer/` has a numpydoc docstring: a one-line summary ending with a period; a
  Parameters section naming every parameter of a function, method or
  constructor (a dataclass's fields); a Returns (or Yields) section where a
  function returns a value.  Checked on the source (ast), so that a new
  definition without one fails here.  Public: at a module's top level, the
  names its `__all__` lists (every name without a leading underscore where
  it has none); in a class, every name without a leading underscore.
- Each module has a curated `__all__`: its names exist, a module lists only
  what it defines (the packages re-export), and `help(generator)` and
  `help(optimizer)` show each of them with its summary.
- The Examples sections run as doctests.  Examples that compile an FMU are
  marked to skip.  The examples that simulate use
  `fmu_path`, the double slider's FMU (variant lagrange-pd, every
  sensitivity); their generation line is marked to skip, and the suite's
  session fixture builds that FMU with the same call.
"""
import ast
import doctest
import importlib
import pkgutil
import pydoc
import re
from pathlib import Path

import pytest

from codesign import generator
from codesign import optimizer
from conftest import DOUBLE_SLIDER, ROOT

PACKAGES = [generator, optimizer]
SOURCES = sorted(p for package in PACKAGES for p in Path(package.__file__).parent.rglob("*.py"))
# a docstring describes the code as it is: no account of how it came to be (a
# "this ... session" or an adverb of earlier times), no path outside the repository
BANNED = re.compile(r"\bthis\s+session\b|\bprevious(?:ly)\b|shared/", re.I)
SECTION = re.compile(r"^(\w[\w ]*)\n-{3,}$", re.M)


def _modules(package):
    names = [package.__name__]
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if not info.name.endswith("__main__"):          # runs the command line on import
            names.append(info.name)
    return sorted(names)


MODULES = [name for package in PACKAGES for name in _modules(package)]


def _sections(doc):
    """{section title: its text} of a numpydoc docstring."""
    doc = doc or ""
    heads = list(SECTION.finditer(doc))
    return {m.group(1): doc[m.end():heads[k + 1].start() if k + 1 < len(heads) else len(doc)]
            for k, m in enumerate(heads)}


def _documented_names(section):
    """The names a Parameters section documents (``a, b : float`` gives a and b)."""
    names = set()
    for line in section.splitlines():
        if line.strip() and not line.startswith(" "):
            head = line.split(" : ", 1)[0]
            names.update(n.strip().lstrip("*") for n in head.split(","))
    return names


def _parameters(fn):
    args = fn.args
    names = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
    names += [a.arg for a in (args.vararg, args.kwarg) if a is not None]
    return [n for n in names if n not in ("self", "cls")]


def _returns_a_value(fn):
    """True if `fn` itself (not a nested function) returns something other than None."""
    todo = list(fn.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            continue
        if isinstance(node, ast.Return) and node.value is not None and not (
                isinstance(node.value, ast.Constant) and node.value.value is None):
            return True
        todo.extend(ast.iter_child_nodes(node))
    return False


def _is_property(fn):
    return any(isinstance(d, ast.Name) and d.id == "property"
               or isinstance(d, ast.Attribute) and d.attr in ("setter", "cached_property")
               for d in fn.decorator_list)


def _is_dataclass(cls):
    return any((d.func if isinstance(d, ast.Call) else d).__dict__.get("id") == "dataclass"
               for d in cls.decorator_list)


def _declared_doc(value):
    """The description a study-file key carries: ``key(convert, default, "doc")``."""
    if isinstance(value, ast.Call) and getattr(value.func, "id", None) == "key":
        docs = value.args[2:3] + [k.value for k in value.keywords if k.arg == "doc"]
        return any(isinstance(d, ast.Constant) and str(d.value).strip() for d in docs)
    return False


def _constructor_parameters(cls):
    """The constructor's parameters; a dataclass's fields, but for those that
    carry their own description (the study file's keys, `spec.key`)."""
    for node in cls.body:
        if isinstance(node, ast.FunctionDef) and node.name == "__init__":
            return _parameters(node)
    if _is_dataclass(cls):
        return [n.target.id for n in cls.body if isinstance(n, ast.AnnAssign)
                and isinstance(n.target, ast.Name) and not _declared_doc(n.value)]
    return []


def _declared_all(tree):
    """The names a module's literal ``__all__`` lists, or None if it has none."""
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            return set(ast.literal_eval(node.value))
    return None


def _problems(path):
    """What is missing from the docstrings of one source file, as messages."""
    tree = ast.parse(path.read_text())
    exported = _declared_all(tree)
    where = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name
    out = []
    if not ast.get_docstring(tree):
        out.append(f"{where}: the module has no docstring")

    def check(node, qualname, params, returns):
        doc = ast.get_docstring(node)
        if not doc:
            out.append(f"{where}: {qualname} has no docstring")
            return
        lines = doc.splitlines()
        if not lines[0].strip().endswith(".") or (len(lines) > 1 and lines[1].strip()):
            out.append(f"{where}: {qualname}: the summary is not one line ending with a period")
        sections = _sections(doc)
        if params:
            documented = set()
            for title in ("Parameters", "Attributes", "Other Parameters"):
                documented |= _documented_names(sections.get(title, ""))
            missing = [p for p in params if p not in documented]
            if missing:
                out.append(f"{where}: {qualname}: Parameters does not document "
                           f"{', '.join(missing)}")
        if returns and not ({"Returns", "Yields"} & set(sections)):
            out.append(f"{where}: {qualname} returns a value but has no Returns section")
        if BANNED.search(doc):
            out.append(f"{where}: {qualname}: the docstring tells a history or names shared/")

    def public(node, prefix):
        if not prefix and exported is not None:          # the module's __all__ decides
            return node.name in exported
        return not node.name.startswith("_")

    def walk(body, prefix):
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and public(node, prefix):
                prop = _is_property(node)
                check(node, prefix + node.name, [] if prop else _parameters(node),
                      not prop and _returns_a_value(node))
            elif isinstance(node, ast.ClassDef) and public(node, prefix):
                check(node, prefix + node.name, _constructor_parameters(node), False)
                walk(node.body, prefix + node.name + ".")
    walk(tree.body, "")
    return out


def test_every_public_definition_has_a_numpydoc_docstring():
    problems = [p for path in SOURCES for p in _problems(path)]
    assert not problems, "\n".join(problems)


def test_the_docstring_check_can_fail(tmp_path):
    """The check finds each kind of omission it claims to find."""
    bad = tmp_path / "bad.py"
    bad.write_text('''
def undocumented(a):
    return a


def no_sections(a, b):
    """Adds.

    Nothing else.
    """
    return a + b


class Thing:
    """Two lines
    of summary."""

    def __init__(self, size):
        self.size = size

    @property
    def area(self):
        """The area (a property needs no sections)."""
        return self.size ** 2

    def _private(self):
        return 1
''')
    assert _problems(bad) == [
        "bad.py: the module has no docstring",
        "bad.py: undocumented has no docstring",
        "bad.py: no_sections: Parameters does not document a, b",
        "bad.py: no_sections returns a value but has no Returns section",
        "bad.py: Thing: the summary is not one line ending with a period",
        "bad.py: Thing: Parameters does not document size",
    ]


def test_the_docstring_check_follows_all(tmp_path):
    """Where a module has an ``__all__``, its top-level names outside it are
    internal; the members of a class it lists are checked all the same."""
    module = tmp_path / "listed.py"
    module.write_text('''"""A module."""
__all__ = ["Listed"]


def helper(a):
    return a


class Listed:
    """Listed."""

    def method(self, b):
        """Without sections."""
        return b
''')
    assert _problems(module) == [
        "listed.py: Listed.method: Parameters does not document b",
        "listed.py: Listed.method returns a value but has no Returns section",
    ]


def test_each_module_has_a_curated_all():
    for name in MODULES:
        module = importlib.import_module(name)
        assert hasattr(module, "__all__"), f"{name} has no __all__"
        names = list(module.__all__)
        assert len(names) == len(set(names)), f"{name}.__all__ repeats a name"
        for n in names:
            assert hasattr(module, n), f"{name}.__all__ lists {n!r}, which it does not have"
            obj = getattr(module, n)
            if not hasattr(module, "__path__"):           # a module lists what it defines
                assert getattr(obj, "__module__", name) == name, \
                    f"{name}.__all__ re-exports {n} from {obj.__module__}"
            assert (getattr(obj, "__doc__", None) or "").strip(), f"{name}.{n} has no docstring"


# what the README, the user guide and the model files import from each package
ENTRY_POINTS = {
    "codesign.generator": {"LagrangianModel", "MultibodyModel", "PDController", "StateSpaceController",
                  "Variant", "quintic_blend", "load_model", "generate_fmu",
                  "ModelDefinitionError"},
    "codesign.optimizer": {"FMURunner", "SimulationError", "DesignProblem", "solve", "load_study",
                  "run_study", "FinalValue"},
}


@pytest.mark.parametrize("package", PACKAGES, ids=lambda p: p.__name__)
def test_help_shows_a_documented_api(package):
    name = package.__name__
    text = pydoc.plain(pydoc.render_doc(package))
    for n in package.__all__:
        summary = getattr(package, n).__doc__.strip().splitlines()[0]
        assert n in text and summary in text, f"help({name}) does not show {n}: {summary}"
    assert ENTRY_POINTS[name] <= set(package.__all__)
    # the module docstring names the entry points
    for n in ENTRY_POINTS[name] & {"LagrangianModel", "MultibodyModel", "generate_fmu",
                                   "load_model", "DesignProblem", "run_study"}:
        assert n in package.__doc__, f"{name}'s docstring does not name {n}"


@pytest.fixture(scope="module")
def fmu_path(build_fmu):
    return str(build_fmu(DOUBLE_SLIDER, "lagrange-pd", "all").path)


@pytest.mark.parametrize("name", MODULES)
def test_the_examples_run(name, fmu_path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                        # examples that write files write here
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = finder.find(module, name, globs={**vars(module), "fmu_path": fmu_path})
    for test in tests:
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} example(s) of {name} failed (output above)"


def test_every_builder_returns_the_problem(fmu_path):
    """The documented rule of DesignProblem: each add_* method returns the
    problem itself, so that declarations chain."""
    from codesign.optimizer import DesignProblem, FinalValue, Samples
    problem = DesignProblem(fmu_path)
    builders = sorted(n for n in dir(problem) if n.startswith("add_"))
    assert builders == ["add_auxiliary_var", "add_case", "add_constraint", "add_design_var",
                        "add_objective", "add_screen"]
    calls = {"add_design_var": lambda: problem.add_design_var("L"),
             "add_auxiliary_var": lambda: problem.add_auxiliary_var("beta", 0.0, 1.0),
             "add_case": lambda: problem.add_case("long", base={"L": 2.0}),
             "add_objective": lambda: problem.add_objective("J", FinalValue("J")),
             "add_constraint": lambda: problem.add_constraint("x1", Samples("x1"), upper=3.0),
             "add_screen": lambda: problem.add_screen("any", lambda design: None)}
    for name in builders:
        assert calls[name]() is problem, name
    problem.setup()
    problem.close()
