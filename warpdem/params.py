"""One declaration of a parameter: unit, allowed range or choices, default and description.

A :class:`Parameter` is declared once, where its owner is: as a dataclass field through
:func:`setting` (the scene schema, the opener shapes, :class:`~warpdem.materials.Material`) or in
a table (:data:`~warpdem.materials.LAW_PARAMETERS`). The same declaration checks a value
(:meth:`Parameter.check`, whose error is :func:`~warpdem.errors.bad_value`'s one form, naming
the key, the value and the range), lists the parameter in the docs and gives its default.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .errors import DIMENSIONLESS, ConfigError, bad_value, check_range, range_text

__all__ = ["DIMENSIONLESS", "REQUIRED", "Parameter", "parameter_of", "parameters", "setting", "suggest"]

REQUIRED: Any = dataclasses.MISSING
"""Default of a parameter that must be given."""


_OWN: Any = object()  # Parameter.field(): keep the parameter's own default


def suggest(name: str, allowed: Sequence[str]) -> str:
    """``" (did you mean 'x'?)"`` for the allowed name closest to a misspelt ``name``, or ``""``."""
    close = difflib.get_close_matches(name, list(allowed), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


@dataclass(frozen=True)
class Parameter:
    """A parameter's unit, allowed values, default and description.

    ``unit`` is the SI unit (``"m"``, ``"N/m^3"``), :data:`DIMENSIONLESS` for a ratio or
    coefficient, ``""`` where none is declared (a name, a switch). A number must lie within
    ``low``/``high`` (each end closed unless ``low_open``/``high_open``; a missing end is
    unbounded), applied to every element of a list; a string must be one of ``choices``; a list
    must hold ``length`` values when that is given. ``default`` is :data:`REQUIRED` for a
    parameter that must be given.
    """

    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    # a factory, because MISSING as a plain default would make the field required
    default: Any = dataclasses.field(default_factory=lambda: REQUIRED)
    doc: str = ""
    choices: tuple[str, ...] | None = None
    length: int | None = None

    @property
    def bounded(self) -> bool:
        """Whether a range is declared."""
        return self.low is not None or self.high is not None

    @property
    def range(self) -> str:
        """The allowed range as messages and docs write it (``"(0, 1]"``), ``""`` if none."""
        return range_text(self.low, self.high, self.low_open, self.high_open) if self.bounded else ""

    @property
    def allowed(self) -> str:
        """The allowed values for the docs: choices (``a | b``), the range, or ``""``."""
        return " | ".join(self.choices) if self.choices else self.range

    @property
    def required(self) -> bool:
        """Whether the parameter has no default and must be given."""
        return self.default is REQUIRED

    def check_number(self, key: str, value: Any) -> float:
        """``float(value)`` if it is a number in range, else :class:`ConfigError` naming ``key``."""
        return check_range(key, value, self.low, self.high, not self.low_open, not self.high_open, self.unit)

    def check(self, key: str, value: Any) -> Any:
        """Check one value (a number, a string or a list of them) against this declaration;
        returns it (a number as ``float``)."""
        if isinstance(value, (list, tuple)):
            if self.length is not None and len(value) != self.length:
                raise ConfigError(f"{key} = {value!r}: must hold exactly {self.length} values")
            return [self.check(f"{key}.{i}", v) for i, v in enumerate(value)]
        if isinstance(value, str) and self.choices is not None:
            if value not in self.choices:
                raise bad_value(key, value, "one of " + ", ".join(repr(c) for c in self.choices)
                                + suggest(value, self.choices))
            return value
        if self.bounded:
            return self.check_number(key, value)
        return value

    def field(self, default: Any = _OWN) -> Any:
        """A dataclass field declared by this parameter, with its default or ``default`` (a
        copy for each instance where it is a list or table)."""
        p = self if default is _OWN else dataclasses.replace(self, default=default)
        md = {"parameter": p}
        if isinstance(p.default, (list, dict)):
            return dataclasses.field(default_factory=lambda d=p.default: copy.deepcopy(d), metadata=md)
        return dataclasses.field(default=p.default, metadata=md)


def setting(
    default: Any = REQUIRED,
    *,
    unit: str = "",
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    choices: Sequence[str] | None = None,
    length: int | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field declared as a :class:`Parameter` (its arguments, ``choices`` strings)."""
    return Parameter(unit=unit, low=low, high=high, low_open=low_open, high_open=high_open, default=default,
                     doc=doc, choices=tuple(choices) if choices is not None else None, length=length).field()


_UNDECLARED = Parameter()


def parameter_of(f: dataclasses.Field) -> Parameter:
    """The :class:`Parameter` a dataclass field was declared with (an empty one if none)."""
    return f.metadata.get("parameter", _UNDECLARED)


def parameters(cls: type) -> dict[str, Parameter]:
    """Field name -> :class:`Parameter` of a dataclass declared with :func:`setting`."""
    return {f.name: parameter_of(f) for f in dataclasses.fields(cls)}
