"""A small base for dataclasses of tensors (after nerfstudio's ``TensorDataclass``).

A subclass is an ordinary ``@dataclass`` whose fields are tensors of one common *batch shape*
(the leading dimensions) followed by per-field *event* dimensions (a point's 3 coordinates, a
pixel's K weights). Everything that handles the fields one by one is generated from the
dataclass fields, so a new field needs no new code:

- ``.to(device=..., dtype=...)`` (floating tensors take the dtype; bool and integer tensors
  keep theirs), ``.detach()``, ``.replace(**changes)``;
- ``x[index]`` over the batch dimensions (ints, slices, masks, index tensors);
- ``cls.cat(parts, dim)`` and ``cls.stack(parts, dim)`` over the batch dimensions;
- ``.shape`` (the batch shape), ``len(x)``, ``.device``, ``.dtype``.

Declaring the layout (class attributes, both optional):

- ``_event_dims = {"points": 1, "index": 1}``: how many trailing dimensions of a field are not
  batch dimensions (default 0);
- ``_unbatched = ("K", "lengths")``: tensor fields (or objects with a ``.to`` method, such as a
  camera) that are not indexed, concatenated or stacked: ``.to`` moves them, ``cat``/``stack``
  take them from the first part (they must be equal in all parts).

Fields that are not tensors (ints, strings, metadata dicts, lists) pass through unchanged; an
optional tensor field may be ``None`` (in all parts of a ``cat``, or in none). Every tensor
field's batch shape must agree, else construction raises a one-line :class:`ShapeError`.

This module is on the ground floor: it imports nothing from torchrecon but the errors.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, TypeVar

import torch

from torchrecon.errors import ShapeError

T = TypeVar("T", bound="TensorDataclass")


class TensorDataclass:
    """Base of dataclasses of tensors with a common batch shape (see the module doc).

    Subclasses are declared with ``@dataclass``; one that defines its own ``__post_init__``
    calls ``super().__post_init__()`` at its end (after its own normalisation), which checks
    the batch shapes.
    """

    _event_dims: ClassVar[dict[str, int]] = {}
    _unbatched: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        self._batch_shape()

    # ------------------------------------------------------------------ fields
    @classmethod
    def _field_names(cls) -> tuple[str, ...]:
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{cls.__name__}: a TensorDataclass must be declared with @dataclass")
        return tuple(f.name for f in dataclasses.fields(cls))

    def _batched_items(self) -> list[tuple[str, torch.Tensor]]:
        """``(name, tensor)`` of the batched tensor fields that are set."""
        out = []
        for name in self._field_names():
            if name in self._unbatched:
                continue
            v = getattr(self, name)
            if isinstance(v, torch.Tensor | TensorDataclass):
                out.append((name, v))
        return out

    def _batch_shape(self) -> torch.Size:
        shape: torch.Size | None = None
        first = ""
        for name, v in self._batched_items():
            if isinstance(v, TensorDataclass):
                s = v.shape
            else:
                ev = int(self._event_dims.get(name, 0))
                if v.dim() < ev:
                    raise ShapeError(
                        f"{type(self).__name__}.{name}: expected at least {ev} dimensions, "
                        f"found shape {tuple(v.shape)}"
                    )
                s = v.shape[: v.dim() - ev]
            if shape is None:
                shape, first = s, name
            elif s != shape:
                raise ShapeError(
                    f"{type(self).__name__}.{name}: expected batch shape {tuple(shape)} "
                    f"(as {first}), found {tuple(s)}"
                )
        return torch.Size(()) if shape is None else shape

    # ------------------------------------------------------------------ properties
    @property
    def shape(self) -> torch.Size:
        """The batch shape common to every batched tensor field."""
        return self._batch_shape()

    def __len__(self) -> int:
        s = self.shape
        if len(s) == 0:
            raise TypeError(f"{type(self).__name__}: len() of an unbatched instance")
        return s[0]

    def _tensors(self) -> list[torch.Tensor]:
        out = []
        for name in self._field_names():
            v = getattr(self, name)
            if isinstance(v, torch.Tensor):
                out.append(v)
            elif isinstance(v, TensorDataclass):
                out.extend(v._tensors())
        return out

    @property
    def device(self) -> torch.device:
        """Device of the first tensor field (CPU when there is none)."""
        ts = self._tensors()
        return ts[0].device if ts else torch.device("cpu")

    @property
    def dtype(self) -> torch.dtype:
        """dtype of the first floating tensor field (the default dtype when there is none)."""
        for t in self._tensors():
            if t.is_floating_point():
                return t.dtype
        return torch.get_default_dtype()

    # ------------------------------------------------------------------ generated ops
    def _map(self: T, fn: Callable[[str, Any], Any]) -> T:
        """A copy with ``fn(name, value)`` applied to every field (non-tensors included)."""
        new = copy.copy(self)
        for name in self._field_names():
            object.__setattr__(new, name, fn(name, getattr(self, name)))
        return new

    def to(
        self: T, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> T:
        """A copy on ``device``; floating tensors (and nested objects with ``.to``) in ``dtype``."""

        def mv(_: str, v: Any) -> Any:
            if isinstance(v, torch.Tensor):
                dt = dtype if (dtype is not None and v.is_floating_point()) else None
                return v.to(device=device, dtype=dt)
            if hasattr(v, "to") and callable(v.to) and not isinstance(v, type):
                return v.to(device=device, dtype=dtype)
            if isinstance(v, dict):
                return dict(v)
            return v

        return self._map(mv)

    def detach(self: T) -> T:
        """A copy with every tensor detached from the autograd graph."""

        def dt(_: str, v: Any) -> Any:
            if isinstance(v, torch.Tensor | TensorDataclass):
                return v.detach()
            return v

        return self._map(dt)

    def replace(self: T, **changes: Any) -> T:
        """``dataclasses.replace``: a new instance (``__post_init__`` runs again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def __getitem__(self: T, index: Any) -> T:
        """Index the batch dimensions of every batched field (event dimensions untouched)."""
        nb = len(self.shape)
        if nb == 0:
            raise ShapeError(f"{type(self).__name__}: cannot index an instance with no batch dims")
        idx = index if isinstance(index, tuple) else (index,)
        if any(i is Ellipsis for i in idx):
            raise ShapeError(f"{type(self).__name__}: indexing with ... is not supported")

        def ix(name: str, v: Any) -> Any:
            if name in self._unbatched or not isinstance(v, torch.Tensor | TensorDataclass):
                return v
            return v[idx]

        return self._rebuild(ix)

    def _rebuild(self: T, fn: Callable[[str, Any], Any]) -> T:
        kw = {name: fn(name, getattr(self, name)) for name in self._field_names()}
        return type(self)(**kw)

    # ------------------------------------------------------------------ joining
    @classmethod
    def _join(
        cls: type[T], parts: Sequence[T], dim: int, op: Callable[..., torch.Tensor], what: str
    ) -> T:
        if len(parts) == 0:
            raise ShapeError(f"{cls.__name__}.{what}: expected at least one part, found none")
        for k, p in enumerate(parts):
            if not isinstance(p, cls):
                raise ShapeError(
                    f"{cls.__name__}.{what}: part {k}: expected {cls.__name__}, "
                    f"found {type(p).__name__}"
                )
        nb = len(parts[0].shape) + (1 if what == "stack" else 0)
        d = dim + nb if dim < 0 else dim
        if not 0 <= d < max(nb, 1):
            raise ShapeError(f"{cls.__name__}.{what}: dim {dim} outside the {nb} batch dimensions")
        first = parts[0]
        kw: dict[str, Any] = {}
        for name in cls._field_names():
            vals = [getattr(p, name) for p in parts]
            v0 = vals[0]
            is_t = [isinstance(v, torch.Tensor | TensorDataclass) for v in vals]
            if name in cls._unbatched or not any(is_t):
                if any(isinstance(v, torch.Tensor) for v in vals):
                    for k, v in enumerate(vals[1:], 1):
                        same = isinstance(v, torch.Tensor) and isinstance(v0, torch.Tensor)
                        if not (same and torch.equal(v, v0.to(v.device))):
                            raise ShapeError(
                                f"{cls.__name__}.{what}: field {name!r} is not batched and "
                                f"differs between part 0 and part {k}"
                            )
                kw[name] = getattr(first, name)
                continue
            if not all(is_t):
                raise ShapeError(
                    f"{cls.__name__}.{what}: field {name!r} is None in some parts, set in others"
                )
            if isinstance(v0, TensorDataclass):
                kw[name] = type(v0)._join(vals, d, op, what)
                continue
            try:
                kw[name] = op(vals, dim=d)
            except RuntimeError as e:
                shapes = ", ".join(str(tuple(v.shape)) for v in vals)
                raise ShapeError(
                    f"{cls.__name__}.{what}: field {name!r}: shapes do not fit along batch dim "
                    f"{dim}: {shapes}"
                ) from e
        return cls(**kw)

    @classmethod
    def cat(cls: type[T], parts: Sequence[T], dim: int = 0) -> T:
        """Concatenate ``parts`` along batch dimension ``dim`` (the other batch dims must agree)."""
        return cls._join(parts, dim, torch.cat, "cat")

    @classmethod
    def stack(cls: type[T], parts: Sequence[T], dim: int = 0) -> T:
        """Stack ``parts`` (one batch shape) into a new batch dimension ``dim``."""
        return cls._join(parts, dim, torch.stack, "stack")


__all__ = ["TensorDataclass"]
