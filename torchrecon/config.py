"""The settings layer: typed, documented, validated settings dataclasses and versioned headers.

Every stage's settings are a dataclass deriving from :class:`Settings`::

    @dataclass
    class MatchParams(Settings):
        search_radius: float = setting(45.0, "px around the predicted centroid", min=0)
        ecc_iterations: int = setting(60, "iterations of the ECC alignment", min=1)

and get, from the one base:

- :meth:`Settings.from_dict` (``d, where=...``): unknown keys and wrong types are refused in one
  line naming the field, the expected type and the file (``where``); nested settings, optional
  values, unions, ``Literal`` choices, tuples and lists are converted from their YAML/JSON form
  (ints are accepted for floats, bools are never accepted for numbers);
- :meth:`Settings.to_dict`: a JSON/YAML-safe mapping that :meth:`from_dict` reads back;
- bounds from the field metadata (``min``, ``max``, ``gt``, ``lt``, ``choices``) and the
  subclass's :meth:`Settings.validate` hook, both run by ``__post_init__``, so a settings object
  is valid however it was built;
- :meth:`Settings.from_yaml` (``path, overrides=...``): the file plus command-line overrides
  (``--set key=value``, see :func:`parse_overrides`); a typo'd override names the override,
  not the file.

Besides the settings base this module holds the one YAML reader of the package
(:func:`load_yaml`), the one header check of every versioned file (:func:`check_header`) and
the writer of the resolved settings every command leaves next to its outputs
(:func:`write_resolved_settings`).

This is the ground floor: it imports only :mod:`torchrecon.errors` and :mod:`torchrecon.fileio`.
"""

from __future__ import annotations

import contextvars
import copy
import dataclasses
import inspect
import os
import re
import types
import typing
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, TypeVar, Union

import yaml

from torchrecon.errors import FormatError
from torchrecon.fileio import atomic_write_json

S = TypeVar("S", bound="Settings")
R = TypeVar("R")

SETTINGS_FORMAT = "torchrecon.settings"
SETTINGS_VERSION = 1
SETTINGS_NAME = "settings.json"

# where the object being built comes from (a file, "--set"); read by __post_init__'s errors
_WHERE: contextvars.ContextVar[str | None] = contextvars.ContextVar(
    "torchrecon_where", default=None
)


# ----------------------------------------------------------------------------------- YAML
class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading ``1e-5`` as a float (YAML 1.2) instead of a string."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str, where: str) -> Any:
    """Parse YAML text (safe subset), raising :class:`FormatError` naming ``where`` and the line."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        raise FormatError(f"{where}: not valid YAML{at}: {str(exc).splitlines()[0]}") from None


def load_yaml(path: str | os.PathLike, what: str = "YAML file") -> Any:
    """Read a YAML (or JSON) file; errors name the file (and the line of a syntax error).

    Raises:
        FormatError: no such file, or not valid YAML.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{what}: expected a file at {path}, found none")
    return parse_yaml(path.read_text(encoding="utf-8"), str(path))


def load_yaml_mapping(path: str | os.PathLike, what: str = "YAML file") -> dict[str, Any]:
    """:func:`load_yaml` for a file whose top level must be a mapping (an empty file gives ``{}``)."""
    data = load_yaml(path, what)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise FormatError(
            f"{path}: expected a YAML mapping at the top level, found {type(data).__name__}"
        )
    return data


def dump_yaml(obj: Any) -> str:
    """``obj`` as block-style YAML text, keys in their given order."""
    return yaml.safe_dump(_jsonable(obj), sort_keys=False)


# ---------------------------------------------------------------------------------- headers
def check_header(
    d: Any,
    format: str,
    version: int | Collection[int],
    where: str,
    what: str | None = None,
    format_key: str = "format",
) -> int:
    """The one header check of every versioned file: ``d[format_key] == format`` and
    ``d["version"]`` is ``version`` (or one of them, for readers of older versions).

    Args:
        d: the parsed header (a mapping).
        format: the expected format name, e.g. ``"torchrecon.matte"``.
        version: the version the reader reads, or a collection of accepted versions.
        where: the file (or field) named in errors.
        what: the kind of file named in the version error (default: ``format``).
        format_key: the key holding the format name (``"format"``; the pattern plan uses
            ``"scheme"``).

    Returns:
        The version found.

    Raises:
        FormatError: ``"{where}: expected format 'x', found 'y'"`` or
            ``"{where}: expected {what} version 1, found 7"``.
    """
    if not isinstance(d, Mapping):
        raise FormatError(
            f"{where}: expected a mapping with {format_key} {format!r}, found {type(d).__name__}"
        )
    found = d.get(format_key)
    if found != format:
        raise FormatError(f"{where}: expected {format_key} {format!r}, found {found!r}")
    accepted = {version} if isinstance(version, int) else set(version)
    v = d.get("version")
    if isinstance(v, bool) or v not in accepted:
        want = " or ".join(str(x) for x in sorted(accepted))
        raise FormatError(f"{where}: expected {what or format} version {want}, found {v!r}")
    return int(v)


# ------------------------------------------------------------------------------- fields
def setting(
    default: Any = dataclasses.MISSING,
    doc: str = "",
    *,
    default_factory: Any = dataclasses.MISSING,
    min: float | None = None,
    max: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    choices: Collection[Any] | None = None,
) -> Any:
    """A documented settings field with optional bounds, checked by ``__post_init__``.

    ``min``/``max`` are inclusive, ``gt``/``lt`` exclusive; for a tuple or list every element is
    checked. ``choices`` lists the allowed values. ``None`` (for an optional field) is never
    bounds-checked.
    """
    md: dict[str, Any] = {"doc": doc}
    for k, v in (("min", min), ("max", max), ("gt", gt), ("lt", lt), ("choices", choices)):
        if v is not None:
            md[k] = tuple(v) if k == "choices" else v
    return dataclasses.field(default=default, default_factory=default_factory, metadata=md)


def _bounds_error(f: dataclasses.Field, value: Any) -> str | None:
    md = f.metadata
    if value is None:
        return None
    if "choices" in md and value not in md["choices"]:
        return f"expected one of {list(md['choices'])}, found {value!r}"
    items = value if isinstance(value, (tuple, list)) else (value,)
    for x in items:
        if not isinstance(x, (int, float)) or isinstance(x, bool):
            continue
        for key, ok, sym in (
            ("min", lambda a, b: a >= b, ">="),
            ("max", lambda a, b: a <= b, "<="),
            ("gt", lambda a, b: a > b, ">"),
            ("lt", lambda a, b: a < b, "<"),
        ):
            if key in md and not ok(x, md[key]):
                return f"expected {sym} {md[key]}, found {value!r}"
    return None


# ---------------------------------------------------------------------------- conversion
_NONE = type(None)


class _Mismatch(Exception):
    """A value does not fit a type (internal; turned into a one-line FormatError)."""


def _describe(tp: Any) -> str:
    """Human words for a type annotation: ``"a number"``, ``"a list of 2 integers"``, ..."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return "any value"
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if tp in (Path, os.PathLike):
        return "a path (string)"
    if tp is _NONE:
        return "null"
    if isinstance(tp, type) and issubclass(tp, Settings):
        return f"a mapping of {tp.__name__} fields"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if origin in (tuple, list, Sequence, Collection):
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(set(args)) == 1:
                return f"a list of {len(args)} {_plural(args[0])}"
            return f"a list [{', '.join(_describe(a) for a in args)}]"
        inner = args[0] if args else Any
        return f"a list of {_plural(inner)}"
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        return "a mapping"
    if tp in (list, tuple):
        return "a list"
    return getattr(tp, "__name__", str(tp))


def describe_type(tp: Any) -> str:
    """A type annotation in the words the settings errors use (``"a list of 2 numbers"``)."""
    return _describe(tp)


def _plural(tp: Any) -> str:
    return {bool: "booleans", int: "integers", float: "numbers", str: "strings"}.get(
        tp, f"values ({_describe(tp)})"
    )


def _convert(value: Any, tp: Any, where: str, key: str) -> Any:
    """``value`` (as read from YAML/JSON) converted to the annotation ``tp``, or _Mismatch."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if tp is _NONE:
        if value is None:
            return None
        raise _Mismatch
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _Mismatch
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _Mismatch
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise _Mismatch
    if tp is str:
        if isinstance(value, str):
            return value
        raise _Mismatch
    if tp in (Path, os.PathLike):
        if isinstance(value, (str, os.PathLike)):
            return Path(value)
        raise _Mismatch
    if isinstance(tp, type) and issubclass(tp, Settings):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise _Mismatch
        return tp._from_mapping(value, where, f"{key}.")
    if origin is Literal:
        for a in args:
            if value == a and type(value) is type(a):
                return a
        raise _Mismatch
    if origin in (Union, types.UnionType):
        # exact kinds first, so that 1 stays an int in ``int | float`` and a string a string
        for a in sorted(args, key=lambda a: a is float):
            try:
                return _convert(value, a, where, key)
            except _Mismatch:
                continue
        raise _Mismatch
    if origin in (tuple, list, Sequence, Collection) or tp in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise _Mismatch
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise _Mismatch
            return tuple(_convert(v, a, where, key) for v, a in zip(value, args, strict=True))
        inner = args[0] if args else Any
        out = [_convert(v, inner, where, key) for v in value]
        return tuple(out) if (origin is tuple or tp is tuple) else out
    if origin in (dict, Mapping) or tp in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise _Mismatch
        if len(args) == 2:
            return {
                _convert(k, args[0], where, key): _convert(v, args[1], where, key)
                for k, v in value.items()
            }
        return dict(value)
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise _Mismatch
    return value  # an annotation this layer does not know: accepted as it is


def _jsonable(v: Any) -> Any:
    """A JSON/YAML-safe copy of ``v`` (settings, dataclasses, paths, tuples, tensors, arrays)."""
    if isinstance(v, Settings):
        return v.to_dict()
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [_jsonable(x) for x in v]
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if hasattr(v, "tolist") and callable(v.tolist):  # torch tensors, numpy arrays and scalars
        return v.tolist()
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


# ---------------------------------------------------------------------------- the base
class Settings:
    """Base class of every settings dataclass (derive and decorate with ``@dataclass``).

    Class variables a subclass may set:

    - ``settings_format`` / ``settings_version``: the header of a settings file of this kind;
      :meth:`to_dict` writes it and :meth:`from_dict` checks it where present.
    - ``field_word``: how errors call one field (``"field"``; e.g. ``"threshold"``).

    Subclasses add cross-field checks in :meth:`validate` (called by ``__post_init__``; raise
    :class:`~torchrecon.errors.FormatError` with a ``"field 'x': expected ..., found ..."``
    message, the layer prefixes where the settings came from).
    """

    settings_format: ClassVar[str | None] = None
    settings_version: ClassVar[int] = 1
    field_word: ClassVar[str] = "field"

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        self.check()

    def check(self) -> None:
        """The bounds of every field and :meth:`validate`: run on construction, and by a stage
        again before it uses settings a caller may have changed since (``cfg.x = ...``)."""
        where = _WHERE.get() or type(self).__name__
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            msg = _bounds_error(f, getattr(self, f.name))
            if msg is not None:
                raise FormatError(f"{where}: {self.field_word} '{f.name}': {msg}")
        try:
            self.validate()
        except FormatError as exc:
            raise FormatError(f"{where}: {exc}") from None

    def validate(self) -> None:
        """Cross-field checks of a subclass (the default checks nothing)."""

    # ------------------------------------------------------------------ dicts
    @classmethod
    def field_names(cls) -> list[str]:
        """The names of the settings, in declaration order."""
        return [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]

    @classmethod
    def field_docs(cls) -> dict[str, str]:
        """``{name: doc}`` of every setting (empty string where undocumented)."""
        return {f.name: f.metadata.get("doc", "") for f in dataclasses.fields(cls)}  # type: ignore[arg-type]

    @classmethod
    def _hints(cls) -> dict[str, Any]:
        cache = cls.__dict__.get("_hints_cache")
        if cache is None:
            cache = typing.get_type_hints(cls)
            cls._hints_cache = cache  # type: ignore[attr-defined]
        return cache

    @classmethod
    def _converted(
        cls, d: Mapping[str, Any], where: str, prefix: str = "", partial: bool = False
    ) -> dict[str, Any]:
        """``d``'s values converted to the field types; errors name ``where`` and the field."""
        if not isinstance(d, Mapping):
            raise FormatError(
                f"{where}: expected a mapping of {cls.__name__} fields"
                f"{' at ' + repr(prefix[:-1]) if prefix else ''}, found {type(d).__name__}"
            )
        d = dict(d)
        if cls.settings_format is not None:  # a header is optional, and checked where present
            if "format" in d or "version" in d:
                check_header(d, cls.settings_format, cls.settings_version, where, "settings")
            d.pop("format", None)
            d.pop("version", None)
        names = cls.field_names()
        bad = [k for k in d if k not in names]
        if bad:  # named with its path, e.g. 'inner.widht'
            check_keys({prefix + bad[0]: None}, names, where, cls.field_word)
        hints = cls._hints()
        out: dict[str, Any] = {}
        for k, v in d.items():
            tp = hints[k]
            nested = isinstance(tp, type) and issubclass(tp, Settings)
            if nested and not partial and isinstance(v, Mapping):
                # a partial nested section changes the field's own default, not the class's:
                # ``consolidate: {line_recentre: 3}`` keeps the pipeline's other consolidate
                # settings (its ``default_factory``), as an override of that key would
                base = cls._field_default(k)
                if isinstance(base, tp):
                    v = deep_merge(base.to_dict(), v)
            if partial and nested:
                if not isinstance(v, Mapping):
                    raise FormatError(
                        f"{where}: {cls.field_word} '{prefix}{k}': expected {_describe(tp)}, "
                        f"found {v!r}"
                    )
                out[k] = tp._converted(v, where, f"{prefix}{k}.", partial=True)
                continue
            try:
                out[k] = _convert(v, tp, where, f"{prefix}{k}")
            except _Mismatch:
                raise FormatError(
                    f"{where}: {cls.field_word} '{prefix}{k}': expected {_describe(tp)}, "
                    f"found {v!r}"
                ) from None
            if partial:  # an override is bounds-checked on its own, so the error names it
                msg = _bounds_error(cls._field(k), out[k])
                if msg is not None:
                    raise FormatError(f"{where}: {cls.field_word} '{prefix}{k}': {msg}")
        return out

    @classmethod
    def _field(cls, name: str) -> dataclasses.Field:
        return next(f for f in dataclasses.fields(cls) if f.name == name)  # type: ignore[arg-type]

    @classmethod
    def _field_default(cls, name: str) -> Any:
        """The value field ``name`` takes when not given (its default or a fresh
        ``default_factory()``), or ``dataclasses.MISSING`` for a required field."""
        f = cls._field(name)
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        return dataclasses.MISSING

    @classmethod
    def _from_mapping(cls: type[S], d: Mapping[str, Any], where: str, prefix: str) -> S:
        kw = cls._converted(d, where, prefix)
        fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        for k, v in kw.items():
            msg = _bounds_error(fields[k], v)
            if msg is not None:
                raise FormatError(f"{where}: {cls.field_word} '{prefix}{k}': {msg}")
        missing = [
            f.name
            for f in fields.values()
            if f.init
            and f.name not in kw
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        ]
        if missing:
            raise FormatError(
                f"{where}: {cls.field_word} '{prefix}{missing[0]}': missing (required)"
            )
        token = _WHERE.set(where)
        try:
            return cls(**kw)
        finally:
            _WHERE.reset(token)

    @classmethod
    def from_dict(cls: type[S], d: Mapping[str, Any] | None, where: str | None = None) -> S:
        """Settings from a mapping (``None`` = all defaults), checked field by field.

        Raises:
            FormatError: one line naming ``where`` (default: the class name), the field, what
                was expected and what was found, for an unknown key, a wrong type, a value out
                of bounds or a missing required field.
        """
        return cls._from_mapping(d or {}, where or cls.__name__, "")

    def to_dict(self) -> dict[str, Any]:
        """A JSON/YAML-safe mapping (tuples as lists, nested settings as mappings) that
        :meth:`from_dict` reads back to an equal object; with the header where the class has
        one."""
        out: dict[str, Any] = {}
        if self.settings_format is not None:
            out = {"format": self.settings_format, "version": self.settings_version}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            out[f.name] = _jsonable(getattr(self, f.name))
        return out

    def replace(self: S, **changes: Any) -> S:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    # ------------------------------------------------------------------ files
    @classmethod
    def check_overrides(cls, overrides: Mapping[str, Any], where: str = "--set") -> None:
        """Check the keys and types of a (nested) override mapping, naming the override."""
        cls._converted(overrides, where, partial=True)

    @classmethod
    def from_yaml(
        cls: type[S],
        path: str | os.PathLike | None,
        overrides: Mapping[str, Any] | None = None,
        section: str | None = None,
    ) -> S:
        """Settings from a YAML/JSON file (``None``: the defaults) with overrides on top.

        Args:
            path: the file; ``section`` picks one top-level key of it.
            overrides: a nested mapping (see :func:`parse_overrides`), checked first on its
                own so a typo'd key is reported as an override, then deep-merged into the file.
        """
        d: Mapping[str, Any] = {}
        where = "defaults"
        if path is not None:
            where = str(path)
            d = load_yaml_mapping(path, f"{cls.__name__} file")
            if section is not None:
                d = d.get(section) or {}
        if overrides:
            cls.check_overrides(overrides)
            d = deep_merge(d, overrides)
            where = f"{where} with --set" if path is not None else "--set"
        return cls.from_dict(d, where)


def convert(value: Any, tp: Any, where: str, key: str, what: str = "field") -> Any:
    """One value read from a file, converted to the annotation ``tp`` as :meth:`Settings.from_dict`
    converts a field (ints accepted for floats, bools never for numbers, lists for tuples).

    Raises:
        FormatError: ``"{where}: {what} '{key}': expected {type in words}, found {value!r}"``.
    """
    try:
        return _convert(value, tp, where, key)
    except _Mismatch:
        raise FormatError(
            f"{where}: {what} '{key}': expected {_describe(tp)}, found {value!r}"
        ) from None


def check_keys(
    d: Mapping[str, Any], allowed: Collection[str], where: str, what: str = "field"
) -> None:
    """Refuse a key of ``d`` that is not in ``allowed``, in the words of :meth:`Settings.from_dict`:
    ``"{where}: unknown field 'x' (expected one of: a, b)"``."""
    bad = [k for k in d if k not in allowed]
    if bad:
        raise FormatError(
            f"{where}: unknown {what} '{bad[0]}' (expected one of: {', '.join(map(str, allowed))})"
        )


# ------------------------------------------------------------------ function arguments
def checked_call(
    fn: Callable[..., R], kwargs: Mapping[str, Any], where: str, what: str = "field"
) -> R:
    """``fn(**kwargs)`` with ``kwargs`` (read from a file) checked against ``fn``'s signature:
    unknown names, missing required arguments and values that do not fit the annotations are
    refused in one line naming ``where`` and the argument, as :meth:`Settings.from_dict` does.

    For factories whose keyword arguments are the settings of a file entry (a scene object).
    """
    if not isinstance(kwargs, Mapping):
        raise FormatError(f"{where}: expected a mapping, found {type(kwargs).__name__}")
    sig = inspect.signature(fn)
    hints = typing.get_type_hints(fn)
    params = {
        n: p
        for n, p in sig.parameters.items()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    }
    check_keys(kwargs, list(params), where, what)
    missing = [n for n, p in params.items() if p.default is p.empty and n not in kwargs]
    if missing:
        raise FormatError(f"{where}: {what} '{missing[0]}': missing (required)")
    out = {k: convert(v, hints.get(k, Any), where, k, what) for k, v in kwargs.items()}
    return fn(**out)


# ---------------------------------------------------------------------------- overrides
def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """A deep copy of ``base`` with ``over`` merged into it (mappings merge, the rest replaces)."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def parse_overrides(items: Sequence[str], flag: str = "--set") -> dict[str, Any]:
    """``["rig.camera.width=64", "supersample=1"]`` -> a nested mapping (each VALUE is YAML).

    Raises:
        FormatError: an item without ``=``, a value that is not YAML, or a key that conflicts
            with an earlier one; the message names ``flag`` and the item.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not p for p in key.split(".")):
            raise FormatError(f"{flag}: expected KEY=VALUE, found {item!r}")
        parsed = parse_yaml(value, f"{flag} {key}")
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise FormatError(f"{flag}: {key!r} conflicts with an earlier {flag}")
        if isinstance(node.get(parts[-1]), dict):
            raise FormatError(f"{flag}: {key!r} conflicts with an earlier {flag}")
        node[parts[-1]] = parsed
    return out


def override_paths(overrides: Mapping[str, Any], prefix: str = "") -> list[str]:
    """The dotted key paths of a nested override mapping, e.g. ``["rig.camera.width"]``."""
    out: list[str] = []
    for k, v in overrides.items():
        path = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out += override_paths(v, f"{path}.")
        else:
            out.append(path)
    return out


# ------------------------------------------------------------------------ resolved settings
def resolved_settings(command: str, settings: Mapping[str, Any]) -> dict[str, Any]:
    """The document :func:`write_resolved_settings` writes (header + JSON-safe settings)."""
    return {
        "format": SETTINGS_FORMAT,
        "version": SETTINGS_VERSION,
        "command": command,
        "settings": _jsonable(settings),
    }


def write_resolved_settings(
    out_dir: str | os.PathLike,
    command: str,
    settings: Mapping[str, Any],
    name: str = SETTINGS_NAME,
) -> Path:
    """Write the resolved settings of a run next to its outputs, atomically.

    Args:
        out_dir: the run's output folder (created if missing).
        command: the command that ran, e.g. ``"matte"``.
        settings: ``{name: value}``; values may be :class:`Settings`, dataclasses, paths,
            tuples, tensors; all are written in their JSON form.
        name: the file name (``settings.json``).

    Returns:
        The written file: ``{"format": "torchrecon.settings", "version": 1, "command": ...,
        "settings": {...}}``.
    """
    path = Path(out_dir) / name
    atomic_write_json(path, resolved_settings(command, settings))
    return path


def read_resolved_settings(path: str | os.PathLike) -> dict[str, Any]:
    """Read a file written by :func:`write_resolved_settings` (header checked)."""
    from torchrecon.fileio import read_json

    doc = read_json(path, "settings file")
    check_header(doc, SETTINGS_FORMAT, SETTINGS_VERSION, str(path), "settings")
    return doc


__all__ = [
    "Settings",
    "setting",
    "check_header",
    "checked_call",
    "check_keys",
    "convert",
    "describe_type",
    "load_yaml",
    "load_yaml_mapping",
    "parse_yaml",
    "dump_yaml",
    "deep_merge",
    "parse_overrides",
    "override_paths",
    "resolved_settings",
    "write_resolved_settings",
    "read_resolved_settings",
    "SETTINGS_FORMAT",
    "SETTINGS_VERSION",
    "SETTINGS_NAME",
]
