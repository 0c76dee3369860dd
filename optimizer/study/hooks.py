"""User functions a study file names: screens, design-function constraints,
reported functions.

A reference is "file.py:name" (a Python file, relative to the study file's
folder) or "package.module:name" (importable).  Files are imported once per
process; the study passes the design as a dict plus the entry's options.
This is how mechanism-specific knowledge (the loader's frozen-loop test)
lives next to its model and not in the optimiser.
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from pathlib import Path

from ..errors import StudyFileError

__all__ = ["resolve", "call_screen"]

_modules = {}


def _load_file(path):
    key = str(path.resolve())
    if key not in _modules:
        name = "_codesign_hook_" + hashlib.sha1(key.encode()).hexdigest()[:12]
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except Exception as exc:
            del sys.modules[name]
            raise StudyFileError(f"{path}: importing it failed: {type(exc).__name__}: {exc}") \
                from exc
        _modules[key] = module
    return _modules[key]


def resolve(reference, folder, where, options=None):
    """Find the function a study file names.

    A Python file is imported once per process (under a private module
    name); an importable module by its name.

    Parameters
    ----------
    reference : str
        ``"file.py:name"`` (a file, relative to `folder` unless absolute) or
        ``"package.module:name"``.
    folder : str or pathlib.Path
        The study file's folder.
    where : str
        What names the function (e.g. ``"study.toml: [[screen]] 'stable'"``),
        for the message of an error.
    options : dict, optional
        The entry's options: given, the function must accept
        ``f(design, **options)`` (checked on its signature, where Python has one).

    Returns
    -------
    callable
        The named function.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If the reference is malformed, the file or module does not exist or
        fails to import, it has no callable of that name, or (with `options`)
        it cannot be called with the design and the options.

    Examples
    --------
    >>> resolve("math:hypot", ".", "an example")(3.0, 4.0)
    5.0
    >>> resolve("math:nothing", ".", "an example")
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.StudyFileError: an example: 'math:nothing': math has no function 'nothing'
    >>> resolve("textwrap:dedent", ".", "an example", options={"scale": 2.0})
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.StudyFileError: an example: 'textwrap:dedent' cannot be called as f(design, **options) with options {'scale': 2.0}: got an unexpected keyword argument 'scale'
    """
    target, sep, attr = str(reference).rpartition(":")
    if not sep or not target or not attr:
        raise StudyFileError(f"{where}: {reference!r} must be \"file.py:function\" or "
                             f"\"module:function\"")
    if target.endswith(".py"):
        path = Path(target)
        path = path if path.is_absolute() else Path(folder) / path
        if not path.is_file():
            raise StudyFileError(f"{where}: {reference!r}: the file {path} does not exist")
        module = _load_file(path)
    else:
        try:
            module = importlib.import_module(target)
        except ImportError as exc:
            raise StudyFileError(f"{where}: {reference!r}: cannot import {target!r} ({exc})") \
                from None
    fn = getattr(module, attr, None)
    if not callable(fn):
        raise StudyFileError(f"{where}: {reference!r}: {target} has no function {attr!r}")
    if options is not None:
        _check_call(fn, reference, where, options)
    return fn


def _check_call(fn, reference, where, options):
    """The function takes one positional argument (the design) and the options."""
    try:
        signature = inspect.signature(fn)
    except (TypeError, ValueError):        # a builtin without one: its first call tells
        return
    try:
        signature.bind({}, **options)
    except TypeError as exc:
        raise StudyFileError(f"{where}: {reference!r} cannot be called as f(design, **options) "
                             f"with options {options}: {exc}") from None


def call_screen(fn, design, options, reference, where):
    """Call a screen, and refuse one that fails or returns what a screen does not.

    Parameters
    ----------
    fn : callable
        The screen (`resolve`).
    design : dict
        The design, {variable: value}.
    options : dict
        The entry's options.
    reference : str
        The function as the file names it, for the message.
    where : str
        What names it (e.g. ``"study.toml: [[screen]] 'stable'"``).

    Returns
    -------
    str or None
        None (or "") to accept the design, else the reason it is refused.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If the function raises, or returns something else than None or a string:
        it is not a screen.

    Examples
    --------
    >>> call_screen(lambda d: None if d["c"] > 0 else "c <= 0", {"c": -1.0}, {}, "m:f", "x")
    'c <= 0'
    >>> call_screen(len, {"c": 1.0}, {}, "builtins:len", "study.toml: [[screen]] 's'")
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.StudyFileError: study.toml: [[screen]] 's': function 'builtins:len' returned 1 (int) for the design {'c': 1.0}; a screen returns None to accept the design or the reason to refuse it (a string)
    """
    try:
        reason = fn(design, **options)
    except Exception as exc:
        raise StudyFileError(f"{where}: function {reference!r} failed on the design {design}: "
                             f"{type(exc).__name__}: {exc} (a screen is called as "
                             f"f(design, **options), the design a dict)") from None
    if reason is not None and not isinstance(reason, str):
        raise StudyFileError(f"{where}: function {reference!r} returned {reason!r} "
                             f"({type(reason).__name__}) for the design {design}; a screen "
                             f"returns None to accept the design or the reason to refuse it "
                             f"(a string)")
    return reason
