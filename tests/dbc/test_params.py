"""dbc.params: the one checked-dataclass / TOML-field helper both packages use."""
import dataclasses
import math

import pytest

from dbc.params import ParamError, build, check_instance, describe, flag, param, read_toml


@dataclasses.dataclass(frozen=True)
class _Inner:
    k: float = param(-10, 10, "1/s", "a gain")


@dataclasses.dataclass(frozen=True)
class _Table:
    mass: float = param(0, 100, "kg", "a mass", lo_open=True)
    count: int = param(1, 9, "-", "a count", kind=int)
    stiffness: float = param(1.0, math.inf, "N m/rad", "inf = rigid", default=math.inf, allow_inf=True)
    on: bool = flag("a switch", default=False)
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def _ok(**kw):
    t = {"mass": 5.0, "count": 3, "inner": {"k": 1.0}}
    t.update(kw)
    return build(_Table, t, "tab", "f.toml")


def test_builds_and_converts():
    t = _ok(stiffness=math.inf, count=4.0)
    assert t.count == 4 and isinstance(t.count, int) and t.stiffness == math.inf and t.inner.k == 1.0


@pytest.mark.parametrize("kw,needle", [
    ({"mass": 0.0}, "tab.mass = 0.0 is outside the allowed range (0, 100] kg"),
    ({"mass": math.nan}, "tab.mass = nan is outside"),
    ({"mass": "5"}, "tab.mass = '5': must be a number"),
    ({"count": 2.5}, "tab.count = 2.5: must be an integer"),
    ({"on": 1}, "tab.on = 1: must be true or false"),
    ({"stiffness": -math.inf}, "tab.stiffness = -inf is outside"),
    ({"inner": {"k": 11.0}}, "tab.inner.k = 11.0 is outside"),
    ({"extra": 1}, "unknown key(s) in [tab]: extra"),
])
def test_errors_name_file_key_and_range(kw, needle):
    with pytest.raises(ParamError) as ei:
        _ok(**kw)
    assert str(ei.value).startswith("f.toml: ") and needle in str(ei.value)


def test_inf_only_where_allowed():
    with pytest.raises(ParamError, match="tab.mass = inf"):
        _ok(mass=math.inf)


def test_missing_key_and_table_and_caller_error_class():
    class MyError(ParamError):
        pass

    with pytest.raises(MyError, match=r"missing key\(s\) in \[tab\]: count"):
        build(_Table, {"mass": 1.0, "inner": {"k": 0.0}}, "tab", "f.toml", MyError)
    with pytest.raises(MyError, match=r"missing table \[tab.inner\]"):
        build(_Table, {"mass": 1.0, "count": 1}, "tab", "f.toml", MyError)


def test_check_instance_and_describe(tmp_path):
    with pytest.raises(ParamError, match="tab.inner.k"):
        check_instance(dataclasses.replace(_ok(), inner=_Inner(k=99.0)), "tab", "<code>")
    keys = [r[0] for r in describe(_Table)]
    assert keys == ["mass", "count", "stiffness", "on", "inner.k"]
    p = tmp_path / "bad.toml"
    p.write_text("[x\n")
    with pytest.raises(ParamError, match="not valid TOML"):
        read_toml(p)
    with pytest.raises(ParamError, match="not found"):
        read_toml(tmp_path / "none.toml")
