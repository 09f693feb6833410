"""The settings layer: from_dict/to_dict, bounds, validate, YAML files, overrides, headers."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import pytest

from torchrecon.config import (
    Settings,
    check_header,
    checked_call,
    deep_merge,
    dump_yaml,
    load_yaml,
    load_yaml_mapping,
    override_paths,
    parse_overrides,
    parse_yaml,
    read_resolved_settings,
    setting,
    write_resolved_settings,
)
from torchrecon.errors import FormatError


@dataclass
class Inner(Settings):
    width: int = setting(5, "lines per window", min=1)
    weight: float = setting(0.5, "a weight in [0, 1]", min=0, max=1)


@dataclass
class Outer(Settings):
    settings_format: ClassVar[str | None] = "torchrecon.test_settings"
    settings_version: ClassVar[int] = 2

    name: str = setting("x", "a name")
    iters: tuple[int, ...] = setting((10, 20), "iterations per level", min=0)
    pair: tuple[float, float] = setting((0.1, 0.2), "two numbers", gt=0)
    ior: float | None = setting(None, "fixed IOR (None: estimated)", min=1)
    mode: Literal["a", "b"] = setting("a", "mode")
    flag: bool = setting(False, "a switch")
    path: Path | None = setting(None, "a file")
    inner: Inner = setting(doc="nested", default_factory=Inner)
    extra: dict = setting(doc="free-form", default_factory=dict)
    levels: list[int] = setting(doc="some ints", default_factory=list)

    def validate(self) -> None:
        if self.name == "bad":
            raise FormatError("field 'name': expected not 'bad', found 'bad'")


@dataclass
class Required(Settings):
    n: int = setting(doc="a required count")


@dataclass
class OwnDefaults(Settings):
    """A nested field whose own default differs from its class's (as the full model's
    ``consolidate``, made by a factory)."""

    inner: Inner = setting(doc="nested", default_factory=lambda: Inner(width=9, weight=0.25))


class TestPartialNestedSection:
    def test_a_partial_section_keeps_the_fields_own_defaults(self):
        o = OwnDefaults.from_dict({"inner": {"weight": 0.75}}, "f.yaml")
        assert o.inner == Inner(width=9, weight=0.75)

    def test_an_empty_section_is_the_fields_default(self):
        assert OwnDefaults.from_dict({"inner": {}}) == OwnDefaults()

    def test_a_full_section_replaces_it(self):
        o = OwnDefaults.from_dict({"inner": {"width": 2, "weight": 0.5}})
        assert o.inner == Inner(width=2, weight=0.5)

    def test_an_override_file_and_yaml_agree(self, tmp_path):
        f = tmp_path / "s.yaml"
        f.write_text("inner:\n  weight: 0.75\n")
        assert OwnDefaults.from_yaml(f) == OwnDefaults.from_yaml(None, {"inner": {"weight": 0.75}})
        assert OwnDefaults.from_yaml(f).inner.width == 9

    def test_a_bad_value_still_names_the_field(self):
        with pytest.raises(FormatError, match=r"f\.yaml: field 'inner\.weight'"):
            OwnDefaults.from_dict({"inner": {"weight": 2.0}}, "f.yaml")

    def test_the_full_model_pipeline_defaults_survive_a_partial_section(self):
        from torchrecon.fullmodel.pipeline import FullModelSettings

        d = FullModelSettings()
        s = FullModelSettings.from_dict(
            {"consolidate": {"line_recentre": 3}, "silhouette": {"rim_max_px": 2.0}}
        )
        assert s.consolidate == d.consolidate.replace(line_recentre=3)
        assert s.silhouette == d.silhouette.replace(rim_max_px=2.0)


class TestFromDict:
    def test_defaults(self):
        assert Outer.from_dict(None) == Outer()
        assert Outer.from_dict({}) == Outer()

    def test_conversions(self):
        o = Outer.from_dict(
            {
                "iters": [1, 2, 3],
                "pair": [1, 2.5],
                "ior": 2,
                "mode": "b",
                "flag": True,
                "path": "a/b.txt",
                "inner": {"width": 3},
                "levels": [4, 5],
            },
            "f.yaml",
        )
        assert o.iters == (1, 2, 3) and o.pair == (1.0, 2.5)
        assert isinstance(o.pair[0], float) and isinstance(o.ior, float) and o.ior == 2.0
        assert o.mode == "b" and o.flag is True and o.path == Path("a/b.txt")
        assert o.inner == Inner(width=3) and o.levels == [4, 5]

    def test_unknown_key_names_key_and_file(self):
        with pytest.raises(FormatError, match=r"^f\.yaml: unknown field 'seeed' \(expected one of"):
            Outer.from_dict({"seeed": 1}, "f.yaml")

    def test_unknown_nested_key(self):
        with pytest.raises(FormatError, match=r"f\.yaml: unknown field 'inner\.widht'"):
            Outer.from_dict({"inner": {"widht": 1}}, "f.yaml")

    @pytest.mark.parametrize(
        ("d", "msg"),
        [
            ({"name": 3}, "field 'name': expected a string, found 3"),
            ({"flag": 1}, "field 'flag': expected true or false, found 1"),
            ({"inner": {"width": True}}, "field 'inner.width': expected an integer, found True"),
            ({"inner": {"width": 2.5}}, "field 'inner.width': expected an integer, found 2.5"),
            ({"inner": {"weight": "x"}}, "field 'inner.weight': expected a number, found 'x'"),
            ({"inner": {"weight": False}}, "field 'inner.weight': expected a number, found False"),
            ({"pair": [1, 2, 3]}, "field 'pair': expected a list of 2 numbers"),
            ({"iters": 5}, "field 'iters': expected a list of integers, found 5"),
            ({"mode": "c"}, "field 'mode': expected one of 'a', 'b', found 'c'"),
            ({"ior": "x"}, "field 'ior': expected a number or null, found 'x'"),
            ({"inner": 3}, "field 'inner': expected a mapping of Inner fields, found 3"),
            ({"extra": [1]}, "field 'extra': expected a mapping, found"),
        ],
    )
    def test_wrong_type(self, d, msg):
        with pytest.raises(FormatError, match="^f.yaml: " + msg.replace("(", r"\(")):
            Outer.from_dict(d, "f.yaml")

    def test_bounds_name_the_file(self):
        with pytest.raises(
            FormatError, match=r"^f\.yaml: field 'inner\.width': expected >= 1, found 0"
        ):
            Outer.from_dict({"inner": {"width": 0}}, "f.yaml")
        with pytest.raises(FormatError, match=r"field 'iters': expected >= 0, found \(1, -1\)"):
            Outer.from_dict({"iters": [1, -1]}, "f.yaml")
        with pytest.raises(FormatError, match="field 'pair': expected > 0"):
            Outer.from_dict({"pair": [0, 1]}, "f.yaml")
        with pytest.raises(FormatError, match="field 'ior': expected >= 1, found 0.5"):
            Outer.from_dict({"ior": 0.5}, "f.yaml")

    def test_bounds_on_direct_construction(self):
        with pytest.raises(FormatError, match=r"^Inner: field 'weight': expected <= 1, found 2"):
            Inner(weight=2)
        Outer(ior=None)  # None is not bounds-checked

    def test_validate_hook(self):
        with pytest.raises(FormatError, match="^Outer: field 'name'"):
            Outer(name="bad")
        with pytest.raises(FormatError, match=r"^f\.yaml: field 'name': expected not 'bad'"):
            Outer.from_dict({"name": "bad"}, "f.yaml")

    def test_required_field(self):
        with pytest.raises(FormatError, match="f: field 'n': missing \\(required\\)"):
            Required.from_dict({}, "f")
        assert Required.from_dict({"n": 3}, "f").n == 3

    def test_not_a_mapping(self):
        with pytest.raises(FormatError, match="f: expected a mapping of Outer fields, found list"):
            Outer.from_dict([1], "f")  # type: ignore[arg-type]

    def test_header_checked_where_present(self):
        assert Outer.from_dict({"format": "torchrecon.test_settings", "version": 2}) == Outer()
        with pytest.raises(FormatError, match="f: expected format 'torchrecon.test_settings'"):
            Outer.from_dict({"format": "other", "version": 2}, "f")
        with pytest.raises(FormatError, match="f: expected settings version 2, found 1"):
            Outer.from_dict({"format": "torchrecon.test_settings", "version": 1}, "f")

    def test_field_word(self):
        @dataclass
        class Thresholds(Settings):
            field_word: ClassVar[str] = "threshold"
            offset: float = 1.0

        with pytest.raises(FormatError, match="unknown threshold 'ofset'"):
            Thresholds.from_dict({"ofset": 2.0})

    def test_docs(self):
        assert Inner.field_docs() == {"width": "lines per window", "weight": "a weight in [0, 1]"}
        assert Outer.field_names()[:2] == ["name", "iters"]


class TestToDict:
    def test_round_trip(self):
        o = Outer(
            name="n",
            iters=(1,),
            ior=1.4,
            mode="b",
            path=Path("p"),
            inner=Inner(2, 0.25),
            levels=[1],
        )
        d = o.to_dict()
        assert d["format"] == "torchrecon.test_settings" and d["version"] == 2
        assert d["iters"] == [1] and d["path"] == "p" and d["inner"] == {"width": 2, "weight": 0.25}
        assert json.loads(json.dumps(d)) == d
        assert Outer.from_dict(d) == o
        assert Outer.from_dict(parse_yaml(dump_yaml(o), "y")) == o

    def test_replace_validates(self):
        assert Inner().replace(width=7).width == 7
        with pytest.raises(FormatError, match="width"):
            Inner().replace(width=0)


class TestYaml:
    def test_load_yaml(self, tmp_path):
        p = tmp_path / "a.yaml"
        p.write_text("a: 1e-5\nb: 1.0e3\nc: [1, 2]\nd: 12\n")
        d = load_yaml(p)
        assert d == {"a": 1e-5, "b": 1000.0, "c": [1, 2], "d": 12}
        assert isinstance(d["a"], float) and isinstance(d["d"], int)

    def test_errors_name_the_file(self, tmp_path):
        with pytest.raises(FormatError, match="expected a file at .*missing.yaml, found none"):
            load_yaml(tmp_path / "missing.yaml")
        p = tmp_path / "bad.yaml"
        p.write_text("a: [1, 2\n")
        with pytest.raises(FormatError, match=r"bad\.yaml: not valid YAML \(line \d+\)"):
            load_yaml(p)
        p.write_text("- 1\n")
        with pytest.raises(FormatError, match="bad.yaml: expected a YAML mapping at the top level"):
            load_yaml_mapping(p)
        p.write_text("")
        assert load_yaml_mapping(p) == {}

    def test_from_yaml_with_overrides(self, tmp_path):
        p = tmp_path / "s.yaml"
        p.write_text("name: file\ninner: {width: 3}\n")
        o = Outer.from_yaml(p, parse_overrides(["inner.weight=0.75", "mode=b"]))
        assert o.name == "file" and o.inner == Inner(3, 0.75) and o.mode == "b"
        assert Outer.from_yaml(None, {"name": "y"}).name == "y"
        assert Outer.from_yaml(None) == Outer()

    def test_typo_in_override_names_the_override(self, tmp_path):
        p = tmp_path / "s.yaml"
        p.write_text("name: file\n")
        with pytest.raises(FormatError, match=r"^--set: unknown field 'inner\.widht'"):
            Outer.from_yaml(p, parse_overrides(["inner.widht=3"]))
        with pytest.raises(FormatError, match=r"^--set: field 'inner\.width': expected an integer"):
            Outer.from_yaml(p, parse_overrides(["inner.width=abc"]))
        with pytest.raises(FormatError, match="^--set: field 'inner': expected a mapping"):
            Outer.from_yaml(p, parse_overrides(["inner=3"]))
        with pytest.raises(
            FormatError, match=r"^--set: field 'inner\.width': expected >= 1, found 0"
        ):
            Outer.from_yaml(p, parse_overrides(["inner.width=0"]))

    def test_typo_in_file_names_the_file(self, tmp_path):
        p = tmp_path / "s.yaml"
        p.write_text("seeed: 1\n")
        with pytest.raises(FormatError, match=r"s\.yaml: unknown field 'seeed'"):
            Outer.from_yaml(p)

    def test_section(self, tmp_path):
        p = tmp_path / "s.yaml"
        p.write_text("inner: {width: 4}\n")
        assert Inner.from_yaml(p, section="inner") == Inner(width=4)


class TestOverrides:
    def test_parse(self):
        d = parse_overrides(["a.b=3", "a.c=[1, 2]", "d=x", "e=1e-3", "f=null"])
        assert d == {"a": {"b": 3, "c": [1, 2]}, "d": "x", "e": 1e-3, "f": None}
        assert sorted(override_paths(d)) == ["a.b", "a.c", "d", "e", "f"]

    @pytest.mark.parametrize("item", ["noequals", "=3", "a..b=1"])
    def test_malformed(self, item):
        with pytest.raises(FormatError, match="--set: expected KEY=VALUE"):
            parse_overrides([item])

    def test_bad_yaml_value(self):
        with pytest.raises(FormatError, match="--set a: not valid YAML"):
            parse_overrides(["a=[1"])

    def test_conflicts(self):
        with pytest.raises(FormatError, match="conflicts with an earlier --set"):
            parse_overrides(["a=1", "a.b=2"])
        with pytest.raises(FormatError, match="conflicts with an earlier --set"):
            parse_overrides(["a.b=1", "a=2"])

    def test_deep_merge(self):
        base = {"a": {"b": 1, "c": 2}, "d": [1]}
        out = deep_merge(base, {"a": {"b": 5}, "d": [2]})
        assert out == {"a": {"b": 5, "c": 2}, "d": [2]}
        assert base == {"a": {"b": 1, "c": 2}, "d": [1]}


class TestHeader:
    def test_ok(self):
        assert check_header({"format": "f", "version": 1}, "f", 1, "w") == 1
        assert check_header({"format": "f", "version": 1}, "f", {1, 2}, "w") == 1
        assert check_header({"scheme": "s", "version": 3}, "s", 3, "w", format_key="scheme") == 3

    def test_errors(self):
        with pytest.raises(FormatError, match=r"^x\.json: expected format 'f', found 'g'$"):
            check_header({"format": "g", "version": 1}, "f", 1, "x.json")
        with pytest.raises(FormatError, match=r"^x\.json: expected format 'f', found None$"):
            check_header({"version": 1}, "f", 1, "x.json")
        with pytest.raises(FormatError, match=r"^x: expected matte version 1, found 99$"):
            check_header({"format": "f", "version": 99}, "f", 1, "x", "matte")
        with pytest.raises(FormatError, match=r"expected f version 1 or 2, found True"):
            check_header({"format": "f", "version": True}, "f", (1, 2), "x")
        with pytest.raises(FormatError, match="x: expected a mapping with format 'f', found list"):
            check_header([], "f", 1, "x")


class TestResolvedSettings:
    def test_write_and_read(self, tmp_path):
        import torch

        p = write_resolved_settings(
            tmp_path / "out",
            "matte",
            {"config": Outer(), "capture": Path("c"), "angles": (0.0, 1.0), "t": torch.ones(2)},
        )
        assert p == tmp_path / "out" / "settings.json"
        doc = read_resolved_settings(p)
        assert doc["command"] == "matte"
        s = doc["settings"]
        assert s["capture"] == "c" and s["angles"] == [0.0, 1.0] and s["t"] == [1.0, 1.0]
        assert Outer.from_dict(s["config"]) == Outer()
        assert not list((tmp_path / "out").glob(".*tmp"))

    def test_read_checks_header(self, tmp_path):
        p = tmp_path / "settings.json"
        p.write_text('{"format": "x", "version": 1}')
        with pytest.raises(FormatError, match="expected format 'torchrecon.settings'"):
            read_resolved_settings(p)


class TestCheckedCall:
    @staticmethod
    def make(center: tuple[float, float], radius: float = 1.0, name: str = "x") -> tuple:
        return center, radius, name

    def test_ok(self):
        assert checked_call(self.make, {"center": [1, 2], "radius": 3}, "w") == (
            (1.0, 2.0),
            3.0,
            "x",
        )

    def test_errors(self):
        with pytest.raises(
            FormatError,
            match=r"^w: unknown field 'radus' \(expected one of: center, radius, name\)",
        ):
            checked_call(self.make, {"center": [1, 2], "radus": 3}, "w")
        with pytest.raises(FormatError, match="^w: field 'center': missing"):
            checked_call(self.make, {}, "w")
        with pytest.raises(FormatError, match="^w: field 'radius': expected a number, found True"):
            checked_call(self.make, {"center": [1, 2], "radius": True}, "w")
        with pytest.raises(FormatError, match="^w: expected a mapping, found list"):
            checked_call(self.make, [], "w")  # type: ignore[arg-type]


def test_check_catches_a_field_changed_after_construction():
    """``check()`` re-runs the bounds and ``validate()`` that construction ran, so a stage can
    refuse settings a caller set by hand afterwards."""
    s = Inner()
    s.check()
    s.width = 0
    with pytest.raises(FormatError, match="'width': expected >= 1, found 0"):
        s.check()
