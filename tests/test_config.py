"""dualwarp.config: field docstrings, conversion of JSON values and command-line text, dotted overrides."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from dualwarp.config import ConfigError, choices, convert, field_docs, fields_of, merge, set_path


@dataclass
class Inner:
    """Inner settings."""

    width: int = 4
    """Width [m]."""
    mode: str = field(default="a", metadata=choices("a", "b"))
    """Mode."""

    def __post_init__(self):
        if self.width < 1:
            raise ValueError(f"Inner.width must be >= 1, got {self.width}")


@dataclass
class Base:
    seed: int = 0
    """Seed."""


@dataclass
class Outer(Base):
    names: tuple[str, ...] = ("x",)
    """Names."""
    limit: float | None = None
    """Limit [s]."""
    inner: Inner = field(default_factory=Inner, metadata={"follows": ("seed",)})
    maybe: Inner | None = None
    extra: dict = field(default_factory=dict, metadata=fields_of(Inner))


def test_docstrings_of_a_dataclass_and_its_bases():
    docs = field_docs(Outer)
    assert docs["seed"] == "Seed." and docs["limit"] == "Limit [s]."
    assert field_docs(Inner)["width"] == "Width [m]."


def test_text_and_json_values_take_the_field_type():
    assert convert("3", int) == 3 and convert(3, float) == 3.0 and convert("none", float | None) is None
    assert convert("a, b", tuple[str, ...]) == ("a", "b") and convert('["a"]', tuple[str, ...]) == ("a",)
    assert convert("false", bool) is False and convert('{"width": 2}', Inner) == Inner(width=2)
    for value, hint in (("x", int), (1.5, int), (True, int), ("maybe", bool), (None, int)):
        with pytest.raises(ConfigError, match="expected"):
            convert(value, hint)


def test_dotted_overrides_are_checked_against_the_dataclasses():
    o = Outer()
    assert set_path(o, "inner.width", "7").inner.width == 7 and o.inner.width == 4
    assert set_path(o, "maybe.mode", "b").maybe == Inner(mode="b")
    assert set_path(o, "extra.width", "2").extra == {"width": 2}
    cases = [("inner.depth", "1", "has no field 'depth'; allowed: width, mode"),
             ("inner.width", "0", "must be >= 1"), ("inner.mode", "c", "allowed: a, b"),
             ("extra.width", "0", "must be >= 1"), ("extra.depth", "1", "no field 'depth'"),
             ("inner.seed", "1", "top-level seed"), ("limit.x", "1", "no fields to set")]
    for key, value, message in cases:
        with pytest.raises(ConfigError, match=message) as e:
            set_path(o, key, value)
        assert e.value.key == key and e.value.value == value


def test_merge_fills_nested_fields_from_a_dict():
    o = merge(Outer(), {"names": ["p", "q"], "limit": 3, "inner": {"mode": "b"}, "maybe": {"width": 2}})
    assert o == Outer(names=("p", "q"), limit=3.0, inner=Inner(mode="b"), maybe=Inner(width=2))
    with pytest.raises(ConfigError, match="no field 'nope'"):
        merge(Outer(), {"inner": {"nope": 1}})
