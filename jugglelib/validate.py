"""Input checks at jugglelib's public boundaries, in one place, and the errors a user is meant to see.

Every public entry point checks its input before it acts, and a failed check says what is wrong in one
sentence that names the field, its value and the limit: ``rollouts must be an integer >= 2, got 1``.
Modules raise their own subclass of :class:`InputError` (``ConfigError``, ``PolicyError``, ...) by passing
it as ``error=``, so a caller can catch the kind it cares about.

Two error families decide what the command line does with a failure (:mod:`jugglelib.cli`):

* :class:`JugglelibError` and its subclass :class:`InputError`: an expected failure (bad input, an
  unsafe trajectory, a refused robot request). The command line prints its message in one line.
* anything else: a bug. The command line lets it raise with its traceback.

A bool is never a number here (``True`` is an ``int`` to Python, but a flag passed where a count belongs
is a mistake), and numbers must be finite unless a check says otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np


class JugglelibError(Exception):
    """An expected failure: its message alone tells the user what went wrong and what to do."""


class InputError(JugglelibError, ValueError):
    """Bad input at a public boundary; the message names the field, its value and the limit."""


def is_integer(value: Any) -> bool:
    """True for Python and numpy integers, False for bools (``True`` is not a count)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    """True for Python and numpy reals (finite or not), False for bools and everything else."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def is_a(value: Any, kind: type | tuple[type, ...]) -> bool:
    """``isinstance(value, kind)``, except that a bool is never an int or a float (JSON fields, options)."""
    return isinstance(value, kind) and not isinstance(value, (bool, np.bool_))


def _bounds(minimum: Any, maximum: Any, above: Any) -> str:
    parts = []
    if above is not None:
        parts.append(f"> {above}")
    if minimum is not None:
        parts.append(f">= {minimum}")
    if maximum is not None:
        parts.append(f"<= {maximum}")
    return (" " + " and ".join(parts)) if parts else ""


def apart(value: float, limit: float, digits: int = 6) -> tuple[str, str]:
    """``value`` and ``limit`` printed with ``digits`` significant digits, or with as many more as it takes
    for two different numbers to read differently (6.000001 against 6, not 6 against 6).

    >>> apart(6.0000012, 6.0)
    ('6.000001', '6')
    >>> apart(125.8, 125.0, 4)
    ('125.8', '125')
    """
    value, limit = value + 0.0, limit + 0.0  # -0.0 reads as 0, as it equals 0
    for precision in range(digits, 18):
        shown = f"{value:.{precision}g}", f"{limit:.{precision}g}"
        if shown[0] != shown[1] or value == limit:
            return shown
    return shown


def integer(
    value: Any,
    name: str,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
    error: type[Exception] = InputError,
) -> int:
    """``value`` as an ``int`` if it is an integer within [minimum, maximum], else ``error``."""
    if (
        not is_integer(value)
        or (minimum is not None and value < minimum)
        or (maximum is not None and value > maximum)
    ):
        raise error(f"{name} must be an integer{_bounds(minimum, maximum, None)}, got {value!r}")
    return int(value)


def number(
    value: Any,
    name: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    above: float | None = None,
    unit: str = "",
    error: type[Exception] = InputError,
) -> float:
    """``value`` as a ``float`` if it is a finite real with ``minimum <= value <= maximum`` and
    ``value > above`` (each bound optional), else ``error``. ``unit`` (e.g. ``"s"``) goes into the message.

    >>> number(2, "max_duration", above=0.0, unit="s")
    2.0
    >>> number(True, "max_duration", above=0.0, unit="s")  # a bool is not a number
    Traceback (most recent call last):
    ...
    jugglelib.validate.InputError: max_duration must be a finite number > 0.0 (s), got True
    """
    ok = is_number(value) and math.isfinite(value)
    ok = ok and (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
    ok = ok and (above is None or value > above)
    if not ok:
        where = f" ({unit})" if unit else ""
        raise error(f"{name} must be a finite number{_bounds(minimum, maximum, above)}{where}, got {value!r}")
    return float(value)


def positive(value: Any, name: str, *, unit: str = "", error: type[Exception] = InputError) -> float:
    """A finite number > 0 (a duration, a bound, a rate)."""
    return number(value, name, above=0, unit=unit, error=error)


def one_of(value: Any, name: str, choices: Any, *, error: type[Exception] = InputError) -> Any:
    """``value`` if it is one of ``choices``, else ``error`` listing them."""
    options = list(choices)
    if isinstance(value, bool) or value not in options:
        raise error(f"{name} must be one of {options}, got {value!r}")
    return value


def float_array(
    value: Any,
    name: str,
    *,
    shape: tuple[int | None, ...] | None = None,
    finite: bool = True,
    error: type[Exception] = InputError,
) -> np.ndarray:
    """A fresh float64 copy of ``value`` (the caller's array is never aliased).

    ``shape`` may use None for any length of at least 1 (``(None, 21)``: N >= 1 rows of 21). With ``finite``
    every entry must be finite; the message names the first bad index.
    """
    try:
        array = np.array(value, dtype=float, copy=True)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be an array of numbers, got {type(value).__name__}: {exc}") from None
    if shape is not None and (
        array.ndim != len(shape)
        or any(a < 1 if s is None else s != a for s, a in zip(shape, array.shape, strict=True))
    ):
        expected = (
            "("
            + ", ".join("N" if s is None else str(s) for s in shape)
            + ("," if len(shape) == 1 else "")
            + ")"
        )
        raise error(f"{name} has shape {array.shape}, expected {expected}")
    if finite and not np.all(np.isfinite(array)):
        index = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        where = f"[{', '.join(map(str, index))}]" if index else ""
        raise error(
            f"{name}{where} = {float(array[index])!r} is not finite; every entry must be a finite number"
        )
    return array


def fields(
    data: Any,
    name: str,
    allowed: Iterable[str] | None,
    *,
    required: Iterable[str] = (),
    error: type[Exception] = InputError,
) -> dict:
    """``data`` if it is a dict (a JSON object) with only ``allowed`` keys (any, with None) and every
    ``required`` one."""
    if not isinstance(data, dict):
        raise error(f"{name} must be a JSON object (a dict), got {type(data).__name__}")
    unknown = [] if allowed is None else sorted(set(data) - set(allowed))
    if unknown:
        raise error(f"{name} has unknown setting(s) {unknown}; known: {sorted(allowed)}")
    missing = [key for key in required if key not in data]
    if missing:
        raise error(f"{name} lacks the setting(s) {missing}")
    return data


def probabilities(
    value: Any, name: str, *, count: int | None = None, error: type[Exception] = InputError
) -> np.ndarray:
    """A fresh copy of ``value`` if it is ``count`` (or N >= 1) finite weights >= 0 that sum to 1 (1e-9)."""
    weights = float_array(value, name, shape=(count,), error=error)
    if np.any(weights < 0.0):
        raise error(f"{name} contains {weights.min()!r} < 0; the limit is {name} >= 0")
    total = float(weights.sum())
    if abs(total - 1.0) > PROBABILITY_TOLERANCE:
        raise error(f"{name} sum to {total!r}; they must sum to 1 (tolerance {PROBABILITY_TOLERANCE:g})")
    return weights


PROBABILITY_TOLERANCE = 1e-9  # how far from 1 the sum of weights may be (rounding of N terms)
SYMMETRY_TOLERANCE = 1e-8  # relative asymmetry tolerated in a covariance (it is symmetrised after the check)


def cholesky_or_none(matrix: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor of a symmetric matrix, or None when it is not (numerically) positive definite."""
    try:
        factor = np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(factor)) or not np.all(np.diag(factor) > 0.0):
        return None
    return factor


def _read_only(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for array in arrays:
        array.setflags(write=False)
    return arrays


def gaussian(
    mean: Any,
    cov: Any = None,
    cov_chol: Any = None,
    *,
    names: tuple[str, str] = ("mean", "cov"),
    error: type[Exception] = InputError,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A Gaussian N(mean, cov) given by ``cov`` or by its lower Cholesky factor ``cov_chol`` (one of them).

    ``mean`` (n,) finite; ``cov`` (n, n) finite, symmetric (to ``SYMMETRY_TOLERANCE`` relative) and
    positive definite, or ``cov_chol`` (n, n) finite, lower triangular with a positive diagonal. Returns
    fresh read-only ``(mean, cov, chol)`` with ``cov`` exactly symmetric and ``cov = chol @ chol.T``.
    """
    mean_name, cov_name = names
    mean = float_array(mean, mean_name, shape=(None,), error=error)
    n = mean.shape[0]
    if cov_chol is not None:
        if cov is not None:
            raise error(f"pass either {cov_name} or cov_chol (its lower Cholesky factor), not both")
        chol = float_array(cov_chol, "cov_chol", shape=(n, n), error=error)
        if np.any(np.triu(chol, 1) != 0.0):
            raise error("cov_chol is not lower triangular: it has nonzero entries above the diagonal")
        if not np.all(np.diag(chol) > 0.0):
            raise error(f"cov_chol has diagonal entry {np.diag(chol).min()!r}; the limit is > 0")
        product = chol @ chol.T
        return _read_only(mean, 0.5 * (product + product.T), chol)
    cov = float_array(cov, cov_name, shape=(n, n), error=error)
    asymmetry, scale = float(np.max(np.abs(cov - cov.T))), float(np.max(np.abs(cov)))
    if asymmetry > SYMMETRY_TOLERANCE * scale:
        raise error(
            f"{cov_name} is not symmetric: max |{cov_name} - {cov_name}.T| = {asymmetry:.3g} exceeds "
            f"{SYMMETRY_TOLERANCE:g} * max |{cov_name}| = {SYMMETRY_TOLERANCE * scale:.3g}"
        )
    cov = 0.5 * (cov + cov.T)
    chol = cholesky_or_none(cov)
    if chol is None:
        smallest = float(np.linalg.eigvalsh(cov)[0])
        raise error(
            f"{cov_name} is not positive definite: its smallest eigenvalue is {smallest:.3g}, the limit is > 0"
        )
    return _read_only(mean, cov, chol)
