"""The TOML schema loader names the key path, the value and the allowed range."""

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from hexdob_gcs.schema import ConfigError, from_dict, load_toml, spec


@dataclass(frozen=True)
class Inner:
    tau_s: float = field(default=0.1, metadata=spec(0.0, 1.0, "filter time constant (s)", lo_open=True))
    kind: str = field(default="tustin", metadata=spec(choices=("tustin", "zoh")))


@dataclass(frozen=True)
class Outer:
    rate_hz: int = field(default=100, metadata=spec(1, 1000))
    gains: tuple[float, float, float] = (1.0, 0.0, 0.0)
    inner: Inner = field(default_factory=Inner)


def test_defaults() -> None:
    assert from_dict(Outer, {}) == Outer()


def test_nested_values() -> None:
    o = from_dict(Outer, {"rate_hz": 250, "gains": [1, 2, 3], "inner": {"tau_s": 0.5, "kind": "zoh"}})
    assert o.inner.tau_s == 0.5 and o.gains == (1.0, 2.0, 3.0) and o.rate_hz == 250


@pytest.mark.parametrize(
    ("data", "path", "words"),
    [
        ({"inner": {"tau_s": 0.0}}, "inner.tau_s", "allowed (0.0, 1.0]"),
        ({"inner": {"tau": 0.2}}, "inner.tau", "unknown key"),
        ({"rate_hz": 2.5}, "rate_hz", "integer"),
        ({"rate_hz": True}, "rate_hz", "number"),
        ({"gains": [1, 2]}, "gains", "3 values"),
        ({"inner": {"kind": "euler"}}, "inner.kind", "tustin, zoh"),
        ({"inner": 3}, "inner", "table"),
    ],
)
def test_errors_name_the_key(data: dict, path: str, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        from_dict(Outer, data)
    assert info.value.key_path == path
    assert words in str(info.value)


def test_load_toml_names_file(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[ctl]\nrate_hz = 5000\n")
    with pytest.raises(ConfigError) as info:
        load_toml(Outer, p, section="ctl")
    assert str(p) in str(info.value) and "ctl.rate_hz" in str(info.value)
    p.write_text("rate_hz = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(Outer, p)
    with pytest.raises(ConfigError, match="no such file"):
        load_toml(Outer, tmp_path / "missing.toml")


def test_load_toml_table_reads_one_table_or_names_the_file(tmp_path: Path) -> None:
    from hexdob_gcs.schema import load_toml_table

    p = tmp_path / "c.toml"
    p.write_text("[outer]\nrate_hz = 5\n[other]\nx = 1\n", encoding="utf-8")
    assert load_toml_table(p, "outer") == {"rate_hz": 5}
    assert load_toml_table(p)["other"] == {"x": 1}
    # a file with tables but not the one asked for is the wrong file, not the defaults
    with pytest.raises(ConfigError, match=r"c\.toml: no \[missing\] table \(the file has \[outer\], \[other\]\)"):
        load_toml_table(p, "missing")
    p.write_text("", encoding="utf-8")
    assert load_toml_table(p, "missing") == {}
    p.write_text("rate_hz = 5\n[outer]\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"c\.toml: rate_hz: a key outside any table; .* go under \[outer\]"):
        load_toml_table(p, "outer")
    p.write_text("outer = 3\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"c\.toml: outer: expected a table \[outer\], got int"):
        load_toml_table(p, "outer")
    with pytest.raises(ConfigError, match="is a directory"):
        load_toml_table(tmp_path, "outer")
    with pytest.raises(ConfigError, match="no such file"):
        load_toml_table(tmp_path / "nope.toml")
