"""Errors a user can cause, each naming what was wrong."""
import math


class ConfigError(ValueError):
    """Bad input: names the key, the value given and the allowed range."""


class SimulationError(RuntimeError):
    """The run cannot continue (non-finite state, time step above the stable limit)."""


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
        raise ConfigError(f"{key} = {value!r}: must be a number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} = {value!r}: must be a number") from None
    ok = math.isfinite(v)  # NaN and inf fail every range
    if low is not None:
        ok = ok and (v >= low if low_inclusive else v > low)
    if high is not None:
        ok = ok and (v <= high if high_inclusive else v < high)
    if not ok:
        lo = "(-inf" if low is None else ("[" if low_inclusive else "(") + f"{low:g}"
        hi = "inf)" if high is None else f"{high:g}" + ("]" if high_inclusive else ")")
        u = f" {unit}" if unit else ""
        raise ConfigError(f"{key} = {value!r}{u}: must be in {lo}, {hi}")
    return v
