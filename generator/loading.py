"""Load a model file (a Python file defining VARIANTS) and pick a variant.

A model file defines ``VARIANTS``, a dict from variant names to functions
without arguments that return a model (or `Variant` entries, which add a
description).  The generator's command line and the optimizer's study files
name a model by its file (or the name of a shipped one, in ``fmus/``) and a
variant.

While a model file loads, and while its variant's function runs, the file's
own folder comes first on ``sys.path``, as for ``python file.py``: it can
import a module next to it.  Afterwards sys.path is as before and the
modules imported from that folder are forgotten, so the next model file,
with a sibling module of the same name, imports its own.

Examples
--------
>>> "lagrange-pd" in load_variants("double_slider")
True
>>> model = load_model("double_slider", "lagrange-pd")
>>> model.name, model.formulation
('double_slider_lagrange_pd', 'lagrange')
"""
from __future__ import annotations

import contextlib
import importlib.util
import sys
import warnings
from pathlib import Path

from .errors import GeneratorError, ModelDefinitionError, SelectionError
from .names import check_text

__all__ = ["shipped_models", "Variant", "describe_variant", "load_variants", "load_model"]

SHIPPED_MODELS = Path(__file__).resolve().parent.parent / "fmus"


def shipped_models():
    """The names of the shipped model files (the files of fmus/ that define VARIANTS).

    Returns
    -------
    list of str
        The file names without ``.py``, sorted: what `load_model` accepts as
        a name.
    """
    return sorted(p.stem for p in SHIPPED_MODELS.glob("*.py")
                  if not p.stem.startswith("_") and "VARIANTS" in p.read_text())


def _resolve_model_path(path_or_name) -> Path:
    """The model file's path: `path_or_name` if it is a file, else the shipped model of that name.

    A shipped model may be named ``double_slider`` or ``double-slider`` (as
    the shipped studies are named).  Raises SelectionError if neither exists.
    """
    path = Path(path_or_name)
    if path.is_file():
        return path
    shipped = SHIPPED_MODELS / f"{path.stem.replace('-', '_')}.py"
    if path.suffix in ("", ".py") and len(path.parts) == 1 and shipped.is_file():
        return shipped
    raise SelectionError(f"model file {str(path_or_name)!r} does not exist; give a model "
                         f"file (.py) or a shipped model: {', '.join(shipped_models())}")


class Variant:
    """One entry of a model file's VARIANTS: a function that returns a model, and its description.

    The description is what ``generate-fmu --list-variants`` prints.
    VARIANTS may also hold bare functions: their docstring is the description.
    Calling the variant calls the function.

    Parameters
    ----------
    function : callable
        A function without arguments that returns a `LagrangianModel` or a
        `MultibodyModel`.
    description : str
        What the variant is.

    Raises
    ------
    ModelDefinitionError
        If `function` is not callable or `description` not a string.

    Examples
    --------
    >>> from codesign.generator import LagrangianModel
    >>> VARIANTS = {"small": Variant(lambda: LagrangianModel("small"), "the small one")}
    >>> VARIANTS["small"]().name, describe_variant(VARIANTS["small"])
    ('small', 'the small one')
    """

    def __init__(self, function, description):
        if not callable(function):
            raise ModelDefinitionError(
                f"Variant: {function!r} is not a function returning a model")
        if not isinstance(description, str):
            raise ModelDefinitionError(
                f"Variant: the description must be a string, got {description!r}")
        check_text(description, "Variant: the description")
        self.function = function
        self.description = description

    def __call__(self):
        return self.function()

    def __repr__(self):
        return f"Variant({self.function!r}, {self.description!r})"


def describe_variant(entry) -> str:
    """A variant's description as one paragraph.

    Parameters
    ----------
    entry : Variant or callable
        An entry of VARIANTS.

    Returns
    -------
    str
        A `Variant`'s description, else the whole docstring of the function
        (``''`` if it has none), its whitespace collapsed to single spaces.
    """
    text = entry.description if isinstance(entry, Variant) else (entry.__doc__ or "")
    return " ".join(text.split())


def load_variants(path_or_name) -> dict:
    """Import a model file and return its VARIANTS.

    Parameters
    ----------
    path_or_name : str or pathlib.Path
        A model file, or the name of a shipped model (`shipped_models`).

    Returns
    -------
    dict
        {variant name: Variant or function}, in the file's order.

    Raises
    ------
    SelectionError
        If there is no such file or shipped model.
    ModelDefinitionError
        If the file fails to import (the message gives the error and its
        line) or does not define a valid VARIANTS.
    """
    path = _resolve_model_path(path_or_name)
    with _folder_importable(path.parent):
        return _import_variants(path)


def _import_variants(path):
    """Execute the model file `path` (its folder importable) and check its VARIANTS."""
    module_name = f"_codesign_model_{path.stem}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    # registered while it executes: what dataclasses and pickling look up
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except GeneratorError:
        raise
    except Exception as exc:   # a user's Python error: report it as one line, with where
        raise ModelDefinitionError(f"model file {path}: {_describe(exc)}") from exc
    variants = getattr(module, "VARIANTS", None)
    if not isinstance(variants, dict) or not variants:
        raise ModelDefinitionError(
            f"model file {path} must define VARIANTS = {{'name': function_returning_a_model, ...}}")
    bad = [repr(name) for name, entry in variants.items() if not callable(entry)]
    if bad:
        raise ModelDefinitionError(
            f"model file {path}: VARIANTS[{', '.join(bad)}] is not a function returning a model "
            f"or a codesign.generator.Variant(function, description)")
    return variants


def load_model(path_or_name, variant=None):
    """Load a model file and build one of its variants' models.

    Parameters
    ----------
    path_or_name : str or pathlib.Path
        A model file, or the name of a shipped model (`shipped_models`).
    variant : str, optional
        The variant's name; default the first of VARIANTS.

    Returns
    -------
    Model
        The model the variant's function returns.

    Raises
    ------
    SelectionError
        If there is no such file, shipped model or variant.
    ModelDefinitionError
        If the file or the variant's function fails (the message says where),
        or the function does not return a model.
    """
    path = _resolve_model_path(path_or_name)
    # the folder stays importable while the variants' functions run: they may import
    # a sibling module when called
    with _folder_importable(path.parent):
        variants = _import_variants(path)
        if variant is None:
            variant = next(iter(variants))
        if variant not in variants:
            raise SelectionError(
                f"variant {variant!r} is not defined in {path_or_name}; "
                f"variants: {', '.join(variants)}")
        try:
            model = variants[variant]()
        except GeneratorError:
            raise
        except Exception as exc:
            raise ModelDefinitionError(
                f"variant {variant!r} of {path_or_name}: {_describe(exc)}") from exc
        from .model import Model
        if not isinstance(model, Model):
            raise ModelDefinitionError(
                f"variant {variant!r} of {path_or_name} returned {_short_repr(model)}, not a "
                f"model: its function must return a LagrangianModel or MultibodyModel")
        _check_distinct_name(model, variant, variants, path_or_name)
    return model


def _check_distinct_name(model, variant, variants, where):
    """The FMU is named after the model (its modelIdentifier and its file,
    ``<name>.fmu``): two variants of one file that build models of the same name
    would write the same FMU, one over the other.  The other variants' models are
    built to compare (cheap: declarations only); one that fails is left for its
    own build to report."""
    from .model import Model
    for other, entry in variants.items():
        if other == variant:
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                built = entry()
        except Exception:
            continue
        if isinstance(built, Model) and built.name == model.name:
            raise ModelDefinitionError(
                f"variants {variant!r} and {other!r} of {where} both build a model named "
                f"{model.name!r}: the FMU is named after its model ({model.name}.fmu), so one "
                f"would overwrite the other; give each variant's model its own name "
                f"(the shipped models use <file>_<variant>, such as "
                f"{model.name}_{variant.replace('-', '_')})")


def _sibling_modules(folder):
    """The top-level module names a folder provides: its .py files and its packages."""
    try:
        entries = list(folder.iterdir())
    except OSError:
        return set()
    return ({e.stem for e in entries if e.suffix == ".py" and e.is_file()}
            | {e.name for e in entries if (e / "__init__.py").is_file()})


def _inside(module, folder):
    """Was `module` loaded from a file in `folder` (or below)?"""
    file = getattr(module, "__file__", None)
    if not file:
        return False
    try:
        return Path(file).resolve().is_relative_to(folder)
    except (OSError, ValueError):
        return False


@contextlib.contextmanager
def _folder_importable(folder):
    """A model file's folder first on sys.path while the file loads, as for
    ``python file.py``; afterwards sys.path is as before, the modules imported from
    the folder are forgotten, and a module of the same name as a sibling, imported
    before from elsewhere, is back in place.  So two model files with sibling
    modules of the same name each import their own."""
    folder = Path(folder).resolve()
    entry = str(folder)
    names = _sibling_modules(folder)
    # modules that a sibling shadows (the folder comes first), set aside meanwhile;
    # the built-in ones cannot be shadowed
    shadowed = {name: module for name, module in sys.modules.items()
                if name.partition(".")[0] in names and name not in sys.builtin_module_names
                and not _inside(module, folder)}
    for name in shadowed:
        del sys.modules[name]
    before = set(sys.modules)
    sys.path.insert(0, entry)
    try:
        yield
    finally:
        if entry in sys.path:
            sys.path.remove(entry)
        # only what this load imported from the folder (a package the folder
        # belongs to, such as codesign.fmus, stays); the model file's own module,
        # _codesign_model_<stem>, stays registered as before
        for name in set(sys.modules) - before:
            if not name.startswith("_codesign_model_") and _inside(sys.modules[name], folder):
                del sys.modules[name]
        sys.modules.update(shadowed)


def _short_repr(value):
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _describe(exc):
    """One line: the exception and where in the model file it happened."""
    import traceback
    if isinstance(exc, SyntaxError):
        # raised by the compiler, not in a frame of the file: it carries its own place
        where = f" (line {exc.lineno} of {exc.filename})" if exc.lineno else ""
        return f"{type(exc).__name__}: {exc.msg}{where}"
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" (line {frames[-1].lineno} of {frames[-1].filename})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"
