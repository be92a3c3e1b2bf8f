"""Errors a user can cause, each naming what was wrong.

Every bad value is reported by :func:`bad_value` in one form, ``<key> = <value> <unit>: must be
<rule>`` (``bin.width_m = -0.12 m: must be in (0, 20]``): the key as the user spelled it (the
dotted key of a scene file, ``material 'soil': density`` for an engine object), the value given,
its unit and what was allowed. :func:`check_range` and every declared
:class:`~warpdem.params.Parameter` produce their messages through it.
"""
from __future__ import annotations

import math
import numbers
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ConfigError", "SimulationError", "bad_value", "check_positive", "check_range", "check_vec3",
           "range_text", "unit_text"]

DIMENSIONLESS = "-"
"""The unit of a parameter without dimension (a ratio, a coefficient); shown as no unit in
messages."""


class ConfigError(ValueError):
    """Bad input: names the key, the value given and the allowed range."""


def read_text(path: str | os.PathLike, error: type[ConfigError] = ConfigError) -> str:
    """The UTF-8 text of the file ``path`` (a byte-order mark dropped), else ``error`` naming
    the file: not UTF-8 (the first bad byte), or not readable (a folder, no permission)."""
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a text file: byte {exc.start} is not UTF-8") from None
    except OSError as exc:
        raise error(f"{path}: cannot be read: {exc.strerror or exc}") from None


class SimulationError(RuntimeError):
    """The run cannot continue (non-finite state, time step above the stable limit)."""


def unit_text(unit: str) -> str:
    """The unit as a message shows it after a value: ``" m"``, nothing for none or dimensionless."""
    return f" {unit}" if unit and unit != DIMENSIONLESS else ""


def bad_value(key: str, value: Any, rule: str, unit: str = "") -> ConfigError:
    """The error for ``value`` of ``key``: ``"<key> = <value> <unit>: must be <rule>"``."""
    return ConfigError(f"{key} = {value!r}{unit_text(unit)}: must be {rule}")


def check_whole(key: str, value: Any, low: int, none: str | None = None, why: str = "") -> Any:
    """``value`` unless it is not a whole number (an integer, not a bool) >= ``low``: then a
    :class:`ConfigError` naming ``key``, the value and the range (and ``why``). None passes
    where ``none`` says what None means."""
    if value is None and none is not None:
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        said = f" ({none})" if none else f" ({why})" if why else ""
        raise ConfigError(f"{key} = {value!r}: must be a whole number >= {low}{said}")
    return value


def range_text(low: float | None, high: float | None, low_open: bool = False, high_open: bool = False) -> str:
    """``[low, high)`` as written in messages and docs; a missing bound is infinite (and open)."""
    lo = "(-inf" if low is None else ("(" if low_open else "[") + f"{low:g}"
    hi = "inf)" if high is None else f"{high:g}" + (")" if high_open else "]")
    return f"{lo}, {hi}"


def check_range(
    key: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
    unit: str = "",
) -> float:
    """Return ``float(value)`` or raise :class:`ConfigError` naming key, value and range."""
    if isinstance(value, bool):
        raise bad_value(key, value, "a number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise bad_value(key, value, "a number") from None
    ok = math.isfinite(v)  # NaN and inf fail every range
    exact = value if isinstance(value, numbers.Integral) else v  # 2**63 - 1 is not float(2**63 - 1)
    if low is not None:
        ok = ok and (exact >= low if low_inclusive else exact > low)
    if high is not None:
        ok = ok and (exact <= high if high_inclusive else exact < high)
    if not ok:
        raise bad_value(key, value, "in " + range_text(low, high, not low_inclusive, not high_inclusive), unit)
    return v


def check_positive(key: str, values: np.ndarray, unit: str = "", rule: str = "> 0") -> None:
    """Raise :func:`bad_value` naming the first of ``values`` (an array: radii, ...) that is not
    finite and positive, with ``rule`` as the message states it."""
    values = np.asarray(values, dtype=np.float64)
    bad = ~(np.isfinite(values) & (values > 0.0))
    if np.any(bad):
        raise bad_value(key, float(values[bad][0]), rule, unit)


def check_vec3(key: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array of three finite numbers, else :func:`bad_value` naming ``key``."""
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise bad_value(key, value, "three numbers") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise bad_value(key, value, "three finite numbers")
    return v
