"""SI unit strings -> base-unit exponents, for <UnitDefinitions>.

Accepts Modelica-style unit strings: factors joined by '.', '*' or spaces,
integer exponents written directly ('m2', 's-2') or with '^', one '/' with an
optional parenthesised denominator ('N.m/(rad.s)'), and '1' for
dimensionless.  Composite units of sensitivities, "(rad)/(m)", are reduced
to a canonical name from their exponents ("rad/m").

Examples
--------
>>> parse("N.m/(rad.s)")
(1.0, {'kg': 1, 'm': 2, 's': -3, 'rad': -1})
>>> normalize("(m)/(kg)")
'm/kg'
"""
from __future__ import annotations

import re

from .errors import ModelDefinitionError

__all__ = ["parse", "canonical_name", "normalize"]

BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

# name -> (factor, exponents over BASE)
_KNOWN = {
    "1": (1.0, {}),
    "kg": (1.0, {"kg": 1}), "g": (1e-3, {"kg": 1}),
    "m": (1.0, {"m": 1}), "mm": (1e-3, {"m": 1}), "cm": (1e-2, {"m": 1}),
    "s": (1.0, {"s": 1}), "ms": (1e-3, {"s": 1}),
    "A": (1.0, {"A": 1}), "K": (1.0, {"K": 1}), "mol": (1.0, {"mol": 1}),
    "cd": (1.0, {"cd": 1}),
    "rad": (1.0, {"rad": 1}), "deg": (3.141592653589793 / 180, {"rad": 1}),
    "N": (1.0, {"kg": 1, "m": 1, "s": -2}),
    "J": (1.0, {"kg": 1, "m": 2, "s": -2}),
    "W": (1.0, {"kg": 1, "m": 2, "s": -3}),
    "Pa": (1.0, {"kg": 1, "m": -1, "s": -2}),
    "Hz": (1.0, {"s": -1}),
}

_FACTOR = re.compile(r"^([A-Za-z]+|1)(?:\^?(-?\d+))?$")


def _split_top(text):
    """Split on the top-level '/' (outside parentheses)."""
    depth = 0
    for i, ch in enumerate(text):
        depth += ch == "("
        depth -= ch == ")"
        if ch == "/" and depth == 0:
            return text[:i], text[i + 1:]
    return text, None


def parse(unit: str):
    """Return the factor to SI and the base-unit exponents of a unit string.

    Parameters
    ----------
    unit : str
        A unit string, such as ``N.m/(rad.s)``, ``m/s2`` or ``deg``.

    Returns
    -------
    factor : float
        The value in base units of 1 `unit` (``deg``: pi/180).
    exponents : dict
        {base unit: nonzero integer exponent}, base units from `BASE`.

    Raises
    ------
    ModelDefinitionError
        If a factor of `unit` is not a known unit.
    """
    text = unit.strip()
    if text.startswith("(") and text.endswith(")") and _balanced(text[1:-1]):
        return parse(text[1:-1])
    num, den = _split_top(text)
    factor, exps = _parse_product(num, unit)
    if den is not None:
        f2, e2 = parse(den)
        factor /= f2
        for k, v in e2.items():
            exps[k] = exps.get(k, 0) - v
    return factor, {k: v for k, v in exps.items() if v}


def _balanced(text):
    depth = 0
    for ch in text:
        depth += ch == "("
        depth -= ch == ")"
        if depth < 0:
            return False
    return depth == 0


def _parse_product(text, whole):
    factor, exps = 1.0, {}
    text = text.strip()
    if text.startswith("(") and text.endswith(")") and _balanced(text[1:-1]):
        return parse(text[1:-1])
    for token in re.split(r"[.*\s]+", text):
        if not token:
            continue
        if token.startswith("("):
            f, e = parse(token)
        else:
            m = _FACTOR.match(token)
            if not m or m.group(1) not in _KNOWN:
                raise ModelDefinitionError(
                    f"unit {whole!r}: {token!r} is not a known unit "
                    f"(known: {', '.join(sorted(_KNOWN))})")
            f0, e0 = _KNOWN[m.group(1)]
            power = int(m.group(2) or 1)
            f, e = f0**power, {k: v * power for k, v in e0.items()}
        factor *= f
        for k, v in e.items():
            exps[k] = exps.get(k, 0) + v
    return factor, exps


def canonical_name(exps) -> str:
    """The name of a unit given by its base-unit exponents, as ``kg.m2/(s2.rad)``.

    Parameters
    ----------
    exps : dict
        {base unit: integer exponent}, as `parse` returns.

    Returns
    -------
    str
        The name, base units in the order of `BASE`; ``'1'`` if dimensionless.

    Examples
    --------
    >>> canonical_name({"kg": 1, "m": 2, "s": -2})
    'kg.m2/s2'
    """
    def part(items):
        return ".".join(k if v == 1 else f"{k}{v}" for k, v in items)
    pos = [(k, exps[k]) for k in BASE if exps.get(k, 0) > 0]
    neg = [(k, -exps[k]) for k in BASE if exps.get(k, 0) < 0]
    if not pos and not neg:
        return "1"
    num = part(pos) or "1"
    if not neg:
        return num
    den = part(neg)
    return f"{num}/({den})" if len(neg) > 1 else f"{num}/{den}"


def normalize(unit):
    """The unit name to declare in the FMU, or None for no unit.

    Plain unit strings keep the user's spelling; composite ones (from
    sensitivities, in parentheses) get their canonical name.

    Parameters
    ----------
    unit : str or None
        A unit string, or a sensitivity's composite unit such as ``(rad)/(m)``.

    Returns
    -------
    str or None
        The name to declare; None if `unit` is None or dimensionless.

    Raises
    ------
    ModelDefinitionError
        If `unit` is not a known unit.
    """
    if unit is None:
        return None
    if unit.startswith("("):
        factor, exps = parse(unit)
        name = canonical_name(exps)
        return None if name == "1" else name
    parse(unit)  # validate
    return unit
