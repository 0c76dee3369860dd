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
import sys
from pathlib import Path

from ..errors import StudyFileError

__all__ = ["resolve"]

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


def resolve(reference, folder, where):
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

    Returns
    -------
    callable
        The named function.

    Raises
    ------
    codesign.optimizer.errors.StudyFileError
        If the reference is malformed, the file or module does not exist or
        fails to import, or it has no callable of that name.

    Examples
    --------
    >>> resolve("math:hypot", ".", "an example")(3.0, 4.0)
    5.0
    >>> resolve("math:nothing", ".", "an example")
    Traceback (most recent call last):
    ...
    codesign.optimizer.errors.StudyFileError: an example: 'math:nothing': math has no function 'nothing'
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
    return fn
