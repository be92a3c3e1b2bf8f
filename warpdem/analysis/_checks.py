"""Input validation shared by the analysis routines.

Every check raises :class:`~warpdem.errors.ConfigError` (a :class:`ValueError`) naming the
offending argument and its value, a value out of range in the one form of
:func:`~warpdem.errors.bad_value` (``cell_width = 0.0 m: must be in (0, inf)``), so a bad call
on a saved state fails loudly instead of returning a silently wrong metric. All helpers return
*new* float arrays or read-only views; the caller's data are never written to.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import ConfigError, bad_value, check_positive, check_range

__all__ = [
    "as_positions",
    "as_radii",
    "as_range",
    "as_edges",
    "positive",
    "non_negative",
    "finite",
    "same_length",
]


def _shape(a: np.ndarray) -> str:
    return f"shape {tuple(a.shape)}"


def as_positions(name: str, positions: object) -> np.ndarray:
    """Return ``positions`` as a non-empty, finite (N, 3) float array [m]."""
    a = np.asarray(positions, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ConfigError(f"{name} must have shape (N, 3), got {_shape(a)}")
    if a.shape[0] == 0:
        raise ConfigError(f"{name} is empty ({_shape(a)}); need at least one particle")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} contains non-finite values")
    return a


def as_radii(name: str, radii: object, n: int, positions_name: str) -> np.ndarray:
    """Return ``radii`` as a positive (n,) float array [m]; a scalar is broadcast."""
    r = np.asarray(radii, dtype=float)
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.ndim != 1 or r.shape[0] != n:
        raise ConfigError(
            f"{name} must have {n} entries to match {positions_name}, got {_shape(r)}"
        )
    check_positive(name, r, "m", "in (0, inf)")
    return r


def as_before_after(before_positions: object, before_radii: object, after_positions: object,
                    after_radii: object) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The particles of a bin before and after a pass, checked: ``(before_positions [m] (N, 3),
    before_radii [m] (N,), after_positions (M, 3), after_radii (M,))``."""
    b_pos = as_positions("before_positions", before_positions)
    a_pos = as_positions("after_positions", after_positions)
    b_r = as_radii("before_radii", before_radii, b_pos.shape[0], "before_positions")
    a_r = as_radii("after_radii", after_radii, a_pos.shape[0], "after_positions")
    return b_pos, b_r, a_pos, a_r


def as_range(name: str, value: Sequence[float]) -> tuple[float, float]:
    """Return ``(lo, hi)`` with finite ``lo < hi``."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise bad_value(name, value, "a pair (lo, hi)") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
        raise bad_value(name, value, "a pair (lo, hi) of finite numbers with lo < hi")
    return lo, hi


def as_edges(name: str, edges: object) -> np.ndarray:
    """Return strictly increasing finite bin edges (at least two) [m]."""
    e = np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.shape[0] < 2:
        raise ConfigError(f"{name} must be 1-D with at least 2 edges, got {_shape(e)}")
    if not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0.0):
        raise bad_value(name, e, "finite and strictly increasing")
    return e


def positive(name: str, value: object, unit: str = "") -> float:
    """Return ``value`` as a finite float > 0 (``unit`` names it in the message)."""
    return check_range(name, value, 0.0, None, low_inclusive=False, unit=unit)


def non_negative(name: str, value: object, unit: str = "") -> float:
    """Return ``value`` as a float, refusing one below 0 (``unit`` names it in the message)."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise bad_value(name, value, "a number") from None
    if v < 0.0:  # NaN passes, as a metric of no furrow may be
        raise bad_value(name, value, "in [0, inf)", unit)
    return v


def finite(name: str, value: object, unit: str = "") -> float:
    """Return ``value`` as a finite float (``unit`` names it in the message)."""
    return check_range(name, value, unit=unit)


def same_length(name_a: str, n_a: int, name_b: str, n_b: int) -> None:
    """Raise if two per-particle arrays disagree in length."""
    if n_a != n_b:
        raise ConfigError(
            f"{name_a} has {n_a} entries but {name_b} has {n_b}; they must match"
        )
