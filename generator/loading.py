"""Load a model file (a Python file defining VARIANTS) and pick a variant.

A model file defines ``VARIANTS``, a dict from variant names to functions
without arguments that return a model (or `Variant` entries, which add a
description).  The generator's command line and the optimizer's study files
name a model by its file (or the name of a shipped one, in ``fmus/``) and a
variant.

Examples
--------
>>> "lagrange-pd" in load_variants("double_slider")
True
>>> model = load_model("double_slider", "lagrange-pd")
>>> model.name, model.formulation
('double_slider_lagrange_pd', 'lagrange')
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from .errors import GeneratorError, ModelDefinitionError, SelectionError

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
    module_name = f"_codesign_model_{path.stem}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    # the model file imports the generator; make the project root importable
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
            f"or a generator.Variant(function, description)")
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
    variants = load_variants(path_or_name)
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
    return model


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
