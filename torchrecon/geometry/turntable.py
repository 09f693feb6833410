"""The turntable: one rotation axis in the world and the object's pose at each angle.

Sign convention (the only one in torchrecon, see docs/conventions.md): the object turns by
``angle`` radians **right-handed about** ``dir``. A positive angle turns the object
counter-clockwise as seen from the tip of ``dir`` looking back along it (for ``dir`` = world +z,
counter-clockwise seen from above). The object frame is the world frame at angle 0, so

    p_world = T_world_obj(angle) @ p_obj,      T_obj_world(angle) = T_world_obj(angle)^-1
                                                                  = T_world_obj(-angle).

Every point on the axis stays where it is; angles compose by addition.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.geometry.transforms import axis_angle_to_matrix, se3_from_rt
from torchrecon.shape_check import check_shape

JSON_FIELDS = ("axis_point", "axis_dir")


def _json_vec3(value: Any, where: str) -> list[float]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 3
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
        or not all(math.isfinite(x) for x in value)
    ):
        raise FormatError(f"{where}: expected 3 finite numbers, found {value!r}")
    return [float(x) for x in value]


@dataclass(eq=False)
class TurntableAxis:
    """A turntable's rotation axis: the line through ``point`` along the unit vector ``dir``.

    Attributes:
        point: ``(3,)`` a point on the axis, world metres.
        dir: ``(3,)`` unit direction of the axis (world); the object turns right-handed about it.

    ``point`` and ``dir`` share one dtype and device: those of the tensors given (float64 for
    lists or tuples). ``dir`` is normalised on construction; a zero, non-finite or wrongly
    shaped vector raises :class:`~torchrecon.errors.ShapeError`.
    """

    point: torch.Tensor
    dir: torch.Tensor

    def __post_init__(self) -> None:
        p, d = self.point, self.dir
        p = p if isinstance(p, torch.Tensor) else torch.tensor(p, dtype=torch.float64)
        d = d if isinstance(d, torch.Tensor) else torch.tensor(d, dtype=torch.float64)
        if not p.is_floating_point():
            p = p.to(torch.float64)
        d = d.to(dtype=p.dtype, device=p.device)
        check_shape(p, "3", "TurntableAxis.point")
        check_shape(d, "3", "TurntableAxis.dir")
        if not bool(torch.isfinite(p).all() & torch.isfinite(d).all()):
            raise ShapeError(
                f"TurntableAxis: expected finite point and dir, found {p.tolist()}, {d.tolist()}"
            )
        n = d.norm()
        if float(n) < 1e-12:
            raise ShapeError(f"TurntableAxis.dir: expected a non-zero vector, found {d.tolist()}")
        self.point = p
        self.dir = d / n

    # ------------------------------------------------------------------ basics
    @property
    def dtype(self) -> torch.dtype:
        return self.point.dtype

    @property
    def device(self) -> torch.device:
        return self.point.device

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> TurntableAxis:
        """The same axis on ``device`` / in ``dtype`` (each kept when None)."""
        return TurntableAxis._from_unit(
            self.point.to(device=device, dtype=dtype), self.dir.to(device=device, dtype=dtype)
        )

    @classmethod
    def _from_unit(cls, point: torch.Tensor, dir: torch.Tensor) -> TurntableAxis:  # noqa: A002
        """An axis of trusted tensors (``dir`` already unit): no checks, no renormalisation."""
        out = object.__new__(cls)
        out.point, out.dir = point, dir
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TurntableAxis):
            return NotImplemented
        return torch.equal(self.point.cpu(), other.point.cpu().to(self.dtype)) and torch.equal(
            self.dir.cpu(), other.dir.cpu().to(self.dtype)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable tensors: not hashable

    def __repr__(self) -> str:
        return f"TurntableAxis(point={self.point.tolist()}, dir={self.dir.tolist()})"

    # ------------------------------------------------------------------ poses
    def _angles(
        self, angle: float | torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if isinstance(angle, torch.Tensor) and angle.is_floating_point():
            a = angle
        else:
            a = torch.as_tensor(angle, dtype=self.dtype, device=self.device)
        if not a.is_floating_point():
            a = a.to(self.dtype)
        p = self.point.to(dtype=a.dtype, device=a.device)
        k = self.dir.to(p)
        return a, p, k / k.norm()  # normalised in the working dtype

    def T_world_obj(self, angle: float | torch.Tensor) -> torch.Tensor:
        """The object's pose at ``angle``: ``p_world = T_world_obj(angle) @ p_obj``.

        Args:
            angle: turntable angle(s) in radians, a number or a tensor ``(...,)``; positive turns
                the object counter-clockwise seen from the tip of ``dir``.

        Returns:
            ``(..., 4, 4)`` rigid transforms (``(4, 4)`` for a number), dtype and device of
            ``angle`` when it is a floating tensor, else of the axis.
        """
        a, p, k = self._angles(angle)
        R = axis_angle_to_matrix(k * a[..., None])  # (..., 3, 3)
        t = p - R @ p  # (..., 3)
        return se3_from_rt(R, t)

    def T_obj_world(self, angle: float | torch.Tensor) -> torch.Tensor:
        """The inverse pose, world to object: ``T_world_obj(-angle)``, ``(..., 4, 4)``."""
        a, _, _ = self._angles(angle)
        return self.T_world_obj(-a)

    # ------------------------------------------------------------------ json
    def to_json(self) -> dict:
        """``{"axis_point": [x, y, z], "axis_dir": [x, y, z]}`` (the field of capture.json and of
        rig files)."""
        return {
            "axis_point": [float(x) for x in self.point.detach().cpu().tolist()],
            "axis_dir": [float(x) for x in self.dir.detach().cpu().tolist()],
        }

    @classmethod
    def from_json(cls, d: Any, where: str = "turntable") -> TurntableAxis:
        """Parse ``{"axis_point": [3], "axis_dir": [3]}``; a missing or unknown field, a value
        that is not 3 finite numbers or a zero direction raises :class:`FormatError` naming
        ``where`` and the field."""
        if not isinstance(d, Mapping):
            raise FormatError(f"{where}: expected an object or null, found {type(d).__name__}")
        unknown = sorted(set(d) - set(JSON_FIELDS))
        if unknown:
            raise FormatError(
                f"{where}: unknown field(s) {unknown}; allowed: {sorted(JSON_FIELDS)}"
            )
        for key in JSON_FIELDS:
            if key not in d:
                raise FormatError(f"{where}: missing required field '{key}'")
        point = _json_vec3(d["axis_point"], f"{where}.axis_point")
        axis = _json_vec3(d["axis_dir"], f"{where}.axis_dir")
        if math.hypot(*axis) < 1e-9:
            raise FormatError(f"{where}.axis_dir: expected a non-zero direction, found {axis}")
        return cls(point, axis)

    @classmethod
    def coerce(cls, value: Any, where: str = "turntable") -> TurntableAxis | None:
        """``None`` -> None, a :class:`TurntableAxis` unchanged, a mapping through
        :meth:`from_json`; anything else raises :class:`FormatError`."""
        if value is None or isinstance(value, TurntableAxis):
            return value
        return cls.from_json(value, where)


__all__ = ["TurntableAxis"]
