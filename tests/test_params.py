"""One vocabulary for parameters: every declared parameter has a unit (or is dimensionless), a
range and a description, and a bad value of any kind gives the one message naming its key."""
import dataclasses

import pytest

from warpdem.errors import ConfigError, bad_value, check_range
from warpdem.params import DIMENSIONLESS, REQUIRED, Parameter, parameters, setting
from warpdem.scenes.schema import Validated, from_dict, schema_table


def test_one_message_format():
    assert str(bad_value("bin.width_m", -0.12, "in (0, 20]", "m")) == "bin.width_m = -0.12 m: must be in (0, 20]"
    assert str(bad_value("restitution", 1.5, "in (0, 1]", DIMENSIONLESS)) == "restitution = 1.5: must be in (0, 1]"
    p = Parameter("m", low=0.0, high=20.0, low_open=True)
    for call in (lambda: check_range("bin.width_m", -0.12, 0.0, 20.0, low_inclusive=False, unit="m"),
                 lambda: p.check("bin.width_m", -0.12)):
        with pytest.raises(ConfigError) as err:
            call()
        assert str(err.value) == "bin.width_m = -0.12 m: must be in (0, 20]"
    with pytest.raises(ConfigError, match=r"^x = 'a': must be a number$"):
        p.check("x", "a")
    with pytest.raises(ConfigError, match=r"^x = nan m: must be in \(0, 20\]$"):
        p.check("x", float("nan"))
    assert p.check("x", 3) == 3.0 and isinstance(p.check("x", 3), float)


def test_parameter_range_choices_length_and_default():
    assert Parameter(low=0.0).range == "[0, inf)"
    assert Parameter(high=1.0, high_open=True).range == "(-inf, 1)"
    assert Parameter().range == "" and not Parameter().bounded
    assert Parameter(choices=("a", "b")).allowed == "a | b"
    with pytest.raises(ConfigError, match=r"^k = 'bbe': must be one of 'a', 'bb' \(did you mean 'bb'\?\)$"):
        Parameter(choices=("a", "bb")).check("k", "bbe")
    with pytest.raises(ConfigError, match=r"^k\.1 = -1 m: must be in \[0, inf\)$"):
        Parameter("m", low=0.0).check("k", [1.0, -1])
    with pytest.raises(ConfigError, match=r"must hold exactly 3 values"):
        Parameter("m", length=3).check("k", [1.0])
    assert Parameter().required and not Parameter(default=0.0).required


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Plate(Validated):
    """A test spec checked on construction."""

    width_m: float = setting(0.1, unit="m", low=0.0, low_open=True, doc="plate width")
    count: int = setting(2, unit=DIMENSIONLESS, low=1, doc="how many")
    tilted: bool = setting(False, doc="tilted or not")
    offset_m: list[float] = setting([0.0, 0.0], unit="m", low=-1.0, high=1.0, length=2, doc="offset")

    def check(self, key):
        if self.count > 5 and self.width_m > 0.5:
            raise bad_value(f"{key}.count", self.count, "at most 5 for a plate wider than 0.5 m")


def test_validated_spec_names_the_class_or_the_dotted_key():
    assert _Plate().offset_m == [0.0, 0.0] and _Plate().offset_m is not _Plate().offset_m
    with pytest.raises(ConfigError, match=r"^_Plate\.width_m = -0\.1 m: must be in \(0, inf\)$"):
        _Plate(width_m=-0.1)
    with pytest.raises(ConfigError, match=r"^_Plate\.count = 2\.5: must be an integer$"):
        _Plate(count=2.5)
    with pytest.raises(ConfigError, match=r"^_Plate\.tilted = 'yes': must be true or false$"):
        _Plate(tilted="yes")
    with pytest.raises(ConfigError, match=r"^_Plate\.count = 6: must be at most 5"):
        _Plate(count=6, width_m=0.6)
    with pytest.raises(ConfigError, match=r"^tool\.shape\.width_m = 0\.0 m: must be in \(0, inf\)$"):
        from_dict(_Plate, {"width_m": 0}, "tool.shape")
    with pytest.raises(ConfigError, match=r"^tool\.shape\.offset_m\.1 = 2\.0 m: must be in \[-1, 1\]$"):
        from_dict(_Plate, {"offset_m": [0.0, 2.0]}, "tool.shape")
    with pytest.raises(ConfigError, match=r"^tool\.shape\.count = 6: must be at most 5"):
        from_dict(_Plate, {"count": 6, "width_m": 0.6}, "tool.shape")
    with pytest.raises(ConfigError, match=r"^tool\.shape\.widht_m: unknown key \(did you mean 'width_m'\?\)"):
        from_dict(_Plate, {"widht_m": 0.2}, "tool.shape")
    p = from_dict(_Plate, {"width_m": 1, "count": 3}, "tool.shape")
    assert p == _Plate(width_m=1.0, count=3) and isinstance(p.width_m, float)
    # a construction under another class's key is not given that key
    with pytest.raises(ConfigError, match=r"^_Plate\.width_m"):
        from_dict(_Holder, {"inner": {"width_m": 0.2}, "plate_width_m": -1.0}, "h")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Holder:
    inner: _Plate = setting(REQUIRED)
    plate_width_m: float = setting(0.1, unit="m")

    def check(self, key):
        _Plate(width_m=self.plate_width_m)


def test_parameters_and_schema_table():
    ps = parameters(_Plate)
    assert list(ps) == ["width_m", "count", "tilted", "offset_m"]
    assert ps["width_m"] == Parameter("m", low=0.0, low_open=True, default=0.1, doc="plate width")
    assert schema_table(_Plate)[0] == ("width_m", "a number", "m", "(0, inf)", "0.1")
    assert schema_table(_Plate)[3] == ("offset_m", "a list of numbers", "m", "[-1, 1]", "[0.0, 0.0]")
