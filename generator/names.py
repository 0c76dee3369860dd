"""The rules for names and texts of a model, checked once where they enter.

A name becomes an FMU variable (modelDescription.xml), a SymPy symbol, and
a C string of the generated code; a text (a description, a unit) becomes
an XML attribute.  `check_name` and `check_text` are the one place these
rules live: every declaration of the model API calls them, so a name that
passes is safe in XML, in C strings and as a symbol, and nothing a model
declares is silently taken for something the generator means.

Examples
--------
>>> check_name("L_coupler", "parameter")
>>> check_name("t", "parameter")
Traceback (most recent call last):
...
codesign.generator.errors.ModelDefinitionError: parameter name 't' is reserved (the time symbol); reserved names: t, time, pi, E, the Python keywords and names beginning with cs_
>>> check_text("mass of the rod", "parameter 'm': description")
>>> check_text("nul\\x00", "parameter 'm': description")
Traceback (most recent call last):
...
codesign.generator.errors.ModelDefinitionError: parameter 'm': description 'nul\\x00' contains the control character '\\x00' (at index 3), which modelDescription.xml cannot carry; remove it
"""
from __future__ import annotations

import keyword
import re

from .errors import ModelDefinitionError

__all__ = ["NAME_RULE", "RESERVED_NAMES", "RESERVED_PREFIXES", "check_name", "check_text",
           "forbidden_character"]

NAME_RULE = "use a letter followed by letters, digits or '_'"
# ASCII only, matched as a whole: re.match with '$' would accept a trailing newline
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")

# Names a model cannot declare, and why.  Names the generator derives from a
# declaration (a velocity d<q>, a multiplier output lambda_<joint>_<row>, the
# multibody outputs and parameters) are claimed by the model when it makes
# them, so that a clash is reported as "already used by".  Internal symbols
# (accelerations, multipliers, sensitivities) have names that begin with '_',
# which no declared name can.
RESERVED_NAMES = {
    "t": "the time symbol",
    "time": "the time column of every simulation result (fmpy, FMURunner)",
    # a non-smooth time's expression is read back by tools as Python
    # (optimizer/check.py): these two are its constants
    "pi": "the constant pi in a non-smooth time's expression",
    "E": "the constant e in a non-smooth time's expression",
}
RESERVED_PREFIXES = {"cs_": "the Co-Simulation runtime's variables (cs_rtol, cs_solver, ...)"}
_KEYWORD = "a Python keyword (a non-smooth time's expression is read back as Python)"
_RESERVED_LIST = (f"{', '.join(RESERVED_NAMES)}, the Python keywords and names beginning with "
                  f"{', '.join(RESERVED_PREFIXES)}")


def check_name(name, what, *, reserved=True):
    """Check a declared name: its characters, and (for a variable) the reserved names.

    Parameters
    ----------
    name : str
        The name.
    what : str
        What it names, for the message (``parameter``, ``joint``, ...).
    reserved : bool
        True for a name that becomes an FMU variable or a symbol: the names of
        `RESERVED_NAMES`, the Python keywords and the prefixes of
        `RESERVED_PREFIXES` are refused.  False for a name that only labels
        something (a model, a body, a joint, a controller).

    Raises
    ------
    ModelDefinitionError
        If `name` is not a string of ASCII letters, digits and ``_`` that
        starts with a letter, or is reserved; the message names `what`, the
        name and what is allowed.
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ModelDefinitionError(f"{what} name {name!r} is not allowed: {NAME_RULE}")
    if not reserved:
        return
    why = RESERVED_NAMES.get(name) or (_KEYWORD if keyword.iskeyword(name) else None)
    if why is None:
        why = next((r for prefix, r in RESERVED_PREFIXES.items() if name.startswith(prefix)),
                   None)
    if why is not None:
        raise ModelDefinitionError(
            f"{what} name {name!r} is reserved ({why}); reserved names: {_RESERVED_LIST}")


# what XML 1.0 cannot carry (C0 controls but tab, newline and carriage return;
# surrogates; U+FFFE, U+FFFF), and the DEL and C1 controls, which tools choke on
_FORBIDDEN = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")


def forbidden_character(text):
    """The first character of `text` that an FMU's texts cannot hold, with its index.

    Parameters
    ----------
    text : str
        The text.

    Returns
    -------
    tuple of (str, int) or None
        The character and its index, or None if every character is allowed.
    """
    found = _FORBIDDEN.search(text)
    return None if found is None else (found.group(), found.start())


def check_text(text, what):
    """Check a text that reaches the FMU (a description, a unit): a string without control characters.

    Tabs and newlines are allowed (the XML escapes them); the other control
    characters are not: XML 1.0 cannot carry them at all.

    Parameters
    ----------
    text : str or None
        The text; None is accepted (nothing declared).
    what : str
        The field, for the message (``parameter 'k': description``).

    Raises
    ------
    ModelDefinitionError
        If `text` is not a string, or holds a control character (named by its
        repr and index).
    """
    if text is None:
        return
    if not isinstance(text, str):
        raise ModelDefinitionError(f"{what} must be a string, got {text!r}")
    found = forbidden_character(text)
    if found is not None:
        char, at = found
        raise ModelDefinitionError(
            f"{what} {text!r} contains the control character {char!r} (at index {at}), which "
            f"modelDescription.xml cannot carry; remove it")
