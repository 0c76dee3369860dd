"""The C printer's integer powers: products instead of pow, the same values.

Integer powers of a symbol (|exponent| <= 16) are printed as products by
repeated squaring; the printed C is also valid Python, so it is evaluated
here and compared with the power computed in extended precision (Python's
fractions).  A compound base, or a larger exponent, keeps pow.
"""
from fractions import Fraction

import pytest
import sympy as sp

from codesign.generator.codegen_c import ccode

t = sp.Symbol("t")


@pytest.mark.parametrize("exponent", [e for e in range(-16, 17) if abs(e) >= 2])
def test_integer_powers_of_a_symbol_are_products_with_the_power_s_value(exponent):
    text = ccode(t ** exponent)
    assert "pow" not in text, text
    for value in (0.37, 1.0 + 2.0 ** -30, 1.7, 3.1, 11.0 / 7.0):
        printed = eval(text, {"t": value})
        exact = Fraction(value) ** exponent
        # a squaring doubles the relative error and adds a rounding: at most
        # 15 unit roundoffs at |e| = 16, one more for the reciprocal
        assert abs(Fraction(printed) - exact) <= 8 * 2.0 ** -52 * abs(exact), (text, value)


def test_the_repeated_factor_is_written_once_per_level():
    """t**5 is (t^2)^2 t: the squares are the same expression (the compiler
    computes each once), not five factors."""
    assert ccode(t ** 5) == "(((t)*(t))*((t)*(t))*t)"


@pytest.mark.parametrize("expr", [(t + 1) ** 5, t ** 17, t ** sp.Rational(5, 2)])
def test_compound_bases_and_large_or_fractional_exponents_keep_pow(expr):
    assert "pow(" in ccode(expr)
