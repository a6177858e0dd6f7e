"""The shared input checks: what they accept, what they refuse, and that refusals name field, value and limit."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from jugglelib import validate
from jugglelib.validate import InputError, JugglelibError


class CustomError(InputError):
    pass


@given(st.integers(-1000, 1000), st.integers(-1000, 1000))
def test_integer_accepts_exactly_the_integers_at_or_above_the_minimum(value, minimum):
    if value >= minimum:
        assert validate.integer(value, "n", minimum=minimum) == value
        assert validate.integer(np.int64(value), "n", minimum=minimum) == value
    else:
        with pytest.raises(InputError, match=rf"^n must be an integer >= {minimum}, got {value}$"):
            validate.integer(value, "n", minimum=minimum)


@pytest.mark.parametrize("value", [True, False, np.bool_(True), 1.0, "3", None, [1]])
def test_integer_refuses_bools_floats_and_strings(value):
    with pytest.raises(CustomError, match="count must be an integer"):
        validate.integer(value, "count", error=CustomError)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_number_accepts_exactly_the_finite_values_in_range(value):
    inside = math.isfinite(value) and 0.0 < value <= 5.0
    if inside:
        assert validate.number(value, "epsilon", above=0, maximum=5.0) == value
    else:
        with pytest.raises(InputError) as info:
            validate.number(value, "epsilon", above=0, maximum=5.0, unit="nats")
        message = str(info.value)
        assert message.startswith("epsilon must be a finite number > 0 and <= 5.0 (nats), got ")
        assert message.endswith(repr(value))


@pytest.mark.parametrize("value", [True, "1.0", None, np.bool_(False)])
def test_number_refuses_what_is_not_a_real(value):
    with pytest.raises(InputError):
        validate.positive(value, "max_duration", unit="s")


def test_one_of_lists_the_choices():
    assert validate.one_of("ereps", "algorithm", ["ereps", "cma-es"]) == "ereps"
    with pytest.raises(InputError, match=r"algorithm must be one of \['ereps', 'cma-es'\], got 'sgd'"):
        validate.one_of("sgd", "algorithm", ["ereps", "cma-es"])


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=1, max_size=10))
def test_float_array_copies_and_never_aliases_the_input(values):
    source = np.array(values)
    result = validate.float_array(source, "returns", shape=(None,))
    assert np.array_equal(result, source) and result is not source
    result[...] = 0.0
    assert np.array_equal(source, np.array(values))


def test_float_array_names_the_shape_and_the_first_non_finite_entry():
    with pytest.raises(InputError, match=r"thetas has shape \(3,\), expected \(N, 21\)"):
        validate.float_array(np.zeros(3), "thetas", shape=(None, 21))
    bad = np.zeros((2, 3))
    bad[1, 2] = np.nan
    with pytest.raises(InputError, match=r"thetas\[1, 2\] = nan is not finite"):
        validate.float_array(bad, "thetas")
    with pytest.raises(InputError, match="must be an array of numbers"):
        validate.float_array([[1, 2], [3]], "thetas")


def test_input_errors_are_expected_failures_and_value_errors():
    assert issubclass(InputError, JugglelibError) and issubclass(InputError, ValueError)


# ---- one home for the checks: no module keeps its own "a bool is not a number" test -------------------

PACKAGE = Path(__file__).resolve().parents[1] / "jugglelib"


def own_bool_checks(path: Path) -> list[int]:
    """Lines with ``isinstance(x, bool)`` (or ``np.bool_``, alone or in a tuple): a home-made number check."""

    def names_bool(node: ast.AST) -> bool:
        parts = node.elts if isinstance(node, ast.Tuple) else [node]
        return any(
            (isinstance(p, ast.Name) and p.id == "bool")
            or (isinstance(p, ast.Attribute) and p.attr == "bool_")
            for p in parts
        )

    return sorted(
        node.lineno
        for node in ast.walk(ast.parse(path.read_text(), str(path)))
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "isinstance"
        and len(node.args) == 2
        and names_bool(node.args[1])
    )


CHECKED = sorted(path for path in PACKAGE.rglob("*.py") if path.name != "validate.py")


@pytest.mark.parametrize("path", CHECKED, ids=[p.relative_to(PACKAGE).as_posix() for p in CHECKED])
def test_no_module_keeps_its_own_copy_of_the_number_checks(path):
    assert not own_bool_checks(path), "use jugglelib.validate (is_integer, is_number, is_a, integer, ...)"


def test_the_copy_check_sees_a_home_made_check(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import numpy as np\n"
        "def n(v):\n"
        "    return isinstance(v, int) and not isinstance(v, bool)\n"
        "def m(v):\n"
        "    return isinstance(v, (bool, np.bool_))\n"
    )
    assert own_bool_checks(probe) == [3, 5]
    assert len(CHECKED) > 30 and (PACKAGE / "validate.py") not in CHECKED


@given(
    st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False),
    st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False),
)
@example(0.0, -0.0)  # equal: both read 0
def test_apart_prints_two_different_numbers_differently(value, limit):
    shown = validate.apart(value, limit)
    assert (shown[0] != shown[1]) == (value != limit)
    assert float(shown[0]) == pytest.approx(value, rel=1e-5, abs=1e-300)


def test_a_violation_message_shows_the_excess():
    """A velocity a hair over the limit must not read '|6| rad/s exceeds the limit 6 rad/s'."""
    from jugglelib.safety import Violation

    text = Violation("elbow", "stroke_1->stroke_2", "velocity", 6.0 + 3e-9, 6.0, 0.25).describe()
    assert "|6.000000003| rad/s exceeds the limit 6 rad/s" in text
