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
    """The callable `reference` names ("file.py:name" relative to `folder`, or
    "module:name"); a StudyFileError naming `where` if it cannot be found."""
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
