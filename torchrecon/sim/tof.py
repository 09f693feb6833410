"""The ToF part of the virtual lab: an SR4000-like time-of-flight camera looking at a table.

Scene (world frame: z up, the table top is the plane ``z = 0``, metres):

- a :class:`Table` (bright or dark albedo, optional wood-like texture) above a floor;
- opaque objects: upright cylinders (:func:`cup`, :func:`thermos`), boxes (:func:`tea_box`);
- flat dark patches painted on the table (:class:`FlatPatch`) that look like glass shadows in
  the amplitude image but have a correct depth;
- transparent objects made of coaxial glass parts (:func:`drinking_glass`, :func:`wine_glass`,
  :func:`plastic_mug`), each part a solid or hollow upright cylinder.

Sensor model (:class:`ToFSensorModel`, defaults after the SwissRanger SR4000: 176 x 144 pixels,
40 um pixels behind a 10 mm lens, i.e. f = 250 px, about 39 x 32 degrees). Every pixel is traced
with ``supersample**2`` sub-rays. A sub-ray is followed through glass with Snell refraction at
every interface (total internal reflection is followed as a mirror reflection, at most
``max_steps`` interfaces), accumulating the Fresnel transmittance ``T_F`` and the absorbing
length ``L`` (Beer-Lambert, coefficient ``absorption`` per metre), until it meets an opaque
surface (albedo ``rho``, cosine ``cos``) at geometric path length ``s`` and optical path length
``s_opt`` (glass lengths counted ``ior`` times: a ToF sensor measures time).

The emitter sits at the camera centre, so the light reaching the hit point and the light returning
to the pixel follow the same refracted path: both passes are attenuated,

    amplitude = scale * rho * cos / s^2 * (T_F * exp(-absorption * L))^2  +  specular,

where the specular term is the light mirrored back by the first glass surface,
``scale * ks * R_F(cos_1) * cos_1^shininess / s_1^2`` (Phong lobe around the mirror direction,
``R_F = 1 - T_F`` at that interface). The measured range is the amplitude-weighted mean of the
sub-rays' ranges (phase mixing, linearised), so a pixel looking through a glass reports the
surface *behind* it along the refracted path -- the glass "shadow" of the ICRA 2011 paper -- and a
highlight pulls the range toward the glass surface. The point is placed along the pixel's
straight (unrefracted) centre ray at that range, as the sensor does. Noise: amplitude gets
Gaussian noise ``amp_noise * scale``; range gets Gaussian noise with
``sigma = range_noise * sqrt(a_ref / max(amplitude, a_min))`` (ToF noise falls with the square
root of the signal). Pixels with amplitude below ``a_min`` or range beyond ``max_range`` are
invalid (NaN depth and points).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrecon.config import Settings, checked_call, load_yaml, setting
from torchrecon.errors import FormatError
from torchrecon.geometry.cameras import PinholeCamera, stratified_offsets
from torchrecon.geometry.optics import fresnel_transmittance, refract
from torchrecon.geometry.transforms import look_at, se3_inverse, transform_points
from torchrecon.shape_check import check_shape
from torchrecon.tof_frame import ToFFrame

TABLE_ID = -2
FLOOR_ID = -3
WALL_ID = -4
NONE_ID = -1
_INF = float("inf")
_LIFT = 3e-4


# ---------------------------------------------------------------------------------- scene model
@dataclass
class ToFSensorModel:
    """An SR4000-like sensor. Intrinsics in pixels, noise as described in the module docstring."""

    width: int = 176
    height: int = 144
    fx: float = 250.0
    fy: float = 250.0
    cx: float = 87.5
    cy: float = 71.5
    amplitude_scale: float = 0.45  # amplitude of albedo 1 at 1 m, normal incidence
    amp_noise: float = 0.004  # amplitude noise sigma, in units of amplitude_scale
    range_noise: float = 0.004  # range noise sigma (m) at amplitude a_ref
    a_ref: float = 0.2
    a_min: float = 0.004  # below this amplitude a pixel is invalid
    max_range: float = 5.0
    specular_ks: float = 6.0
    specular_shininess: float = 300.0
    # artefacts of a real sensor (0 = off, the default keeps the ideal model above)
    multipath: float = 0.0  # fraction of the neighbourhood's return that arrives indirectly
    multipath_sigma: float = 12.0  # px, reach of the indirect light in the image
    multipath_delay: float = 0.08  # m, extra optical path of the indirect light
    flying_pixels: float = 0.0  # probability that a depth-edge pixel reports a mixed range
    flying_edge: float = 0.05  # m, range spread in a 3x3 window that makes a depth edge

    def K(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """Intrinsics ``(3, 3)``."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]],
            dtype=dtype,
            device=device,
        )


@dataclass
class Table(Settings):
    """The table top ``z = 0`` over ``x_range x y_range`` and a floor ``z = floor_z`` below it."""

    albedo: float = setting(0.7, "albedo of the table top", min=0)
    x_range: tuple[float, float] = setting((0.2, 2.2), "m, extent of the top along x")
    y_range: tuple[float, float] = setting((-1.0, 1.0), "m, extent of the top along y")
    floor_z: float = setting(-0.75, "m, height of the floor")
    floor_albedo: float = setting(0.3, "albedo of the floor", min=0)
    texture: float = setting(
        0.0, "relative amplitude of a wood-like albedo modulation (0 = uniform)", min=0
    )
    texture_kind: str = setting(
        "wood", "pattern of the albedo modulation", choices=("wood", "checker", "speckle")
    )
    wall_x: float | None = setting(None, "m, a wall x = wall_x behind the table (None: none)")
    wall_albedo: float = setting(0.5, "albedo of the wall", min=0)


@dataclass
class GlassPart:
    """A solid (``inner_radius == 0``) or hollow upright glass cylinder, in object coordinates.

    A hollow part has a solid base of thickness ``bottom`` and is open at the top.
    """

    radius: float
    inner_radius: float
    z_bottom: float
    z_top: float
    bottom: float = 0.0


@dataclass
class TransparentObject:
    """A transparent object standing at ``center`` (x, y) on the table, made of glass parts."""

    name: str
    center: tuple[float, float]
    parts: list[GlassPart]
    ior: float = 1.5
    absorption: float = 40.0  # Beer-Lambert coefficient, 1/m

    @property
    def height(self) -> float:
        return max(p.z_top for p in self.parts)

    @property
    def radius(self) -> float:
        return max(p.radius for p in self.parts)

    @property
    def centroid(self) -> tuple[float, float, float]:
        """Centre of the bounding upright cylinder (the grasp primitive's ground truth)."""
        return (float(self.center[0]), float(self.center[1]), 0.5 * self.height)

    transparent: bool = True


@dataclass
class OpaqueCylinder:
    """An opaque upright cylinder (cup, thermos) with a flat top."""

    name: str
    center: tuple[float, float]
    radius: float
    height: float
    albedo: float
    transparent: bool = False


@dataclass
class OpaqueBox:
    """An opaque box standing on the table, rotated by ``yaw`` about z."""

    name: str
    center: tuple[float, float]
    size: tuple[float, float, float]
    yaw: float
    albedo: float
    transparent: bool = False


@dataclass
class FlatPatch:
    """A flat rectangle of another albedo painted on the table (a dark patch)."""

    name: str
    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float
    albedo: float
    transparent: bool = False


def drinking_glass(
    center: tuple[float, float],
    radius: float = 0.035,
    height: float = 0.12,
    wall: float = 0.002,
    bottom: float = 0.006,
    ior: float = 1.5,
    absorption: float = 40.0,
) -> TransparentObject:
    """A tumbler: hollow cylinder with a solid base."""
    return TransparentObject(
        "glass",
        tuple(center),
        [GlassPart(radius, radius - wall, 0.0, height, bottom)],
        ior,
        absorption,
    )


def plastic_mug(
    center: tuple[float, float],
    radius: float = 0.045,
    height: float = 0.10,
    wall: float = 0.003,
    bottom: float = 0.004,
    ior: float = 1.49,
    absorption: float = 30.0,
) -> TransparentObject:
    """A clear plastic mug (thicker walls, lower index); the handle is left out."""
    o = drinking_glass(center, radius, height, wall, bottom, ior, absorption)
    o.name = "plastic_mug"
    return o


def plastic_cup(
    center: tuple[float, float],
    radius: float = 0.04,
    height: float = 0.11,
    wall: float = 0.0008,
    bottom: float = 0.002,
    ior: float = 1.57,
    absorption: float = 12.0,
) -> TransparentObject:
    """A thin clear PET cup: thin walls, higher index, little absorption (a faint shadow)."""
    o = drinking_glass(center, radius, height, wall, bottom, ior, absorption)
    o.name = "plastic_cup"
    return o


def wine_glass(
    center: tuple[float, float],
    bowl_radius: float = 0.038,
    height: float = 0.17,
    bowl_height: float = 0.08,
    wall: float = 0.0015,
    ior: float = 1.5,
    absorption: float = 45.0,
) -> TransparentObject:
    """A wine glass: a foot disc, a thin solid stem and a hollow bowl (0.5 mm air gaps between
    the parts keep every interface glass-air)."""
    foot = GlassPart(0.032, 0.0, 0.0, 0.004)
    stem_top = height - bowl_height - 0.0005
    stem = GlassPart(0.0045, 0.0, 0.0045, stem_top)
    bowl = GlassPart(bowl_radius, bowl_radius - wall, stem_top + 0.0005, height, 0.004)
    return TransparentObject("wine_glass", tuple(center), [foot, stem, bowl], ior, absorption)


def cup(
    center: tuple[float, float], radius: float = 0.04, height: float = 0.095, albedo: float = 0.8
) -> OpaqueCylinder:
    return OpaqueCylinder("cup", tuple(center), radius, height, albedo)


def thermos(
    center: tuple[float, float], radius: float = 0.05, height: float = 0.28, albedo: float = 0.06
) -> OpaqueCylinder:
    """A black thermos jug: dark in the amplitude image, but with a correct depth."""
    return OpaqueCylinder("thermos", tuple(center), radius, height, albedo)


def tea_box(
    center: tuple[float, float],
    size: tuple[float, float, float] = (0.12, 0.07, 0.09),
    yaw: float = 0.3,
    albedo: float = 0.5,
) -> OpaqueBox:
    return OpaqueBox("box", tuple(center), tuple(size), yaw, albedo)


def dark_patch(
    center: tuple[float, float],
    size: tuple[float, float] = (0.08, 0.06),
    yaw: float = 0.0,
    albedo: float = 0.12,
) -> FlatPatch:
    return FlatPatch("patch", tuple(center), tuple(size), yaw, albedo)


SceneObject = TransparentObject | OpaqueCylinder | OpaqueBox | FlatPatch


@dataclass
class ToFGroundTruth:
    """What the simulator knows and the sensor does not, per pixel of one view.

    Attributes:
        object_id: ``(H, W)`` int64, index into ``scene.objects`` of what the majority of a
            pixel's sub-rays meet first (a glass, an opaque object, a patch), ``-2`` table,
            ``-3`` floor, ``-1`` nothing.
        glass_fraction: ``(H, W)`` fraction of sub-rays that cross a transparent object.
        transmittance: ``(H, W)`` mean one-pass transmittance ``T_F * exp(-absorption * L)``.
        glass_length: ``(H, W)`` mean one-pass path length inside glass (m).
        true_points: ``(H, W, 3)`` camera frame: the first surface (glass included) met by the
            pixel's first sub-ray; NaN where nothing is met.
        clean_points: ``(H, W, 3)`` camera frame: the measured points without noise.
        T_world_cam: ``(4, 4)`` the view's pose.
    """

    object_id: torch.Tensor
    glass_fraction: torch.Tensor
    transmittance: torch.Tensor
    glass_length: torch.Tensor
    true_points: torch.Tensor
    clean_points: torch.Tensor
    T_world_cam: torch.Tensor


# ---------------------------------------------------------------------------------- intersections
def _side_hits(o, d, cx, cy, r, z0, z1, eps):
    """Nearest hit of rays ``(N, 3)`` with M upright cylinder sides. Returns t (N, M)."""
    ox = o[:, None, 0] - cx
    oy = o[:, None, 1] - cy
    dx, dy = d[:, None, 0], d[:, None, 1]
    a = (dx * dx + dy * dy).clamp_min(1e-18)
    b = ox * dx + oy * dy
    c = ox * ox + oy * oy - r * r
    disc = b * b - a * c
    sq = torch.sqrt(disc.clamp_min(0.0))
    best = torch.full_like(disc, _INF)
    for sign in (1.0, -1.0):  # the far root first so the near one overwrites it
        t = (-b + sign * sq) / a
        z = o[:, None, 2] + t * d[:, None, 2]
        ok = (disc > 0) & (t > eps) & (z >= z0) & (z <= z1) & (r > 0)
        best = torch.where(ok & (t < best), t, best)
    return best


def _disc_hits(o, d, cx, cy, rmin, rmax, z, eps):
    """Hits with M horizontal annuli ``rmin <= rho <= rmax`` at height z. Returns t (N, M)."""
    dz = d[:, None, 2]
    dz_safe = torch.where(dz.abs() < 1e-12, torch.full_like(dz, 1e-12), dz)
    t = (z - o[:, None, 2]) / dz_safe
    px = o[:, None, 0] + t * d[:, None, 0] - cx
    py = o[:, None, 1] + t * d[:, None, 1] - cy
    rho2 = px * px + py * py
    ok = (t > eps) & (rho2 <= rmax * rmax) & (rho2 >= rmin * rmin) & (dz.abs() > 1e-12)
    return torch.where(ok, t, torch.full_like(t, _INF))


def _box_hits(o, d, cx, cy, sx, sy, sz, yaw, eps):
    """Hits with M yawed boxes on the table. Returns t (N, M) and the normal (N, M, 3)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    ox, oy = o[:, None, 0] - cx, o[:, None, 1] - cy
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    ldx = c * d[:, None, 0] + s * d[:, None, 1]
    ldy = -s * d[:, None, 0] + c * d[:, None, 1]
    loz, ldz = o[:, None, 2].expand_as(lox), d[:, None, 2].expand_as(lox)
    lo = torch.stack([lox, loy, loz - sz / 2], -1)
    ld = torch.stack([ldx, ldy, ldz], -1)
    half = torch.stack([sx / 2, sy / 2, sz / 2], -1).expand_as(lo)
    ld_safe = torch.where(ld.abs() < 1e-12, torch.full_like(ld, 1e-12), ld)
    t1, t2 = (-half - lo) / ld_safe, (half - lo) / ld_safe
    tmin, tmax = torch.minimum(t1, t2), torch.maximum(t1, t2)
    tn, axis = tmin.max(-1)
    tf = tmax.min(-1).values
    ok = (tn <= tf) & (tn > eps)
    t = torch.where(ok, tn, torch.full_like(tn, _INF))
    ln = -torch.sign(torch.gather(ld_safe, -1, axis.unsqueeze(-1))).squeeze(-1)
    onehot = torch.nn.functional.one_hot(axis, 3).to(o.dtype) * ln.unsqueeze(-1)
    nx = c * onehot[..., 0] - s * onehot[..., 1]
    ny = s * onehot[..., 0] + c * onehot[..., 1]
    return t, torch.stack([nx, ny, onehot[..., 2]], -1)


class _Geometry:
    """All surfaces of a scene as tensors, for batched nearest-hit queries."""

    def __init__(self, scene: ToFScene, dtype, device):
        def T(x):
            return torch.tensor(x, dtype=dtype, device=device)

        sides, discs = [], []  # (cx, cy, r, z0, z1, glass, ior, alpha, albedo, id) / discs
        boxes, patches = [], []
        for oid, obj in enumerate(scene.objects):
            if isinstance(obj, TransparentObject):
                cx, cy = obj.center
                for p in obj.parts:
                    g = (1.0, obj.ior, obj.absorption, 0.0, float(oid))
                    # a part standing on the table is lifted by 0.3 mm so that a ray leaving its
                    # base meets the table top next (and not the floor through it)
                    if p.z_bottom < _LIFT:
                        p = GlassPart(
                            p.radius, p.inner_radius, _LIFT, p.z_top, max(p.bottom - _LIFT, 0.0)
                        )
                    sides.append((cx, cy, p.radius, p.z_bottom, p.z_top, *g))
                    discs.append((cx, cy, 0.0, p.radius, p.z_bottom, *g))
                    if p.inner_radius > 0:
                        zi = p.z_bottom + p.bottom
                        sides.append((cx, cy, p.inner_radius, zi, p.z_top, *g))
                        discs.append((cx, cy, 0.0, p.inner_radius, zi, *g))
                        discs.append((cx, cy, p.inner_radius, p.radius, p.z_top, *g))
                    else:
                        discs.append((cx, cy, 0.0, p.radius, p.z_top, *g))
            elif isinstance(obj, OpaqueCylinder):
                cx, cy = obj.center
                g = (0.0, 1.0, 0.0, obj.albedo, float(oid))
                sides.append((cx, cy, obj.radius, 0.0, obj.height, *g))
                discs.append((cx, cy, 0.0, obj.radius, obj.height, *g))
            elif isinstance(obj, OpaqueBox):
                boxes.append((*obj.center, *obj.size, obj.yaw, obj.albedo, float(oid)))
            elif isinstance(obj, FlatPatch):
                patches.append((*obj.center, *obj.size, obj.yaw, obj.albedo, float(oid)))
            else:  # pragma: no cover - guarded by the scene loader
                raise FormatError(f"ToF scene: unknown object type {type(obj).__name__}")
        self.sides = T(sides).reshape(-1, 10)
        self.discs = T(discs).reshape(-1, 10)
        self.boxes = T(boxes).reshape(-1, 8)
        self.patches = T(patches).reshape(-1, 7)
        self.table = scene.table

    def nearest(self, o, d, eps=2e-6):
        """Nearest hit of rays ``(N, 3)``: t, normal (N, 3), glass, ior, alpha, albedo, id."""
        N = o.shape[0]
        cands = []  # (t (N,), normal (N, 3), attrs (N, 5))
        if self.sides.shape[0]:
            s = self.sides
            t = _side_hits(o, d, s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4], eps)
            tb, idx = t.min(-1)
            p = o + tb.clamp(max=1e6).unsqueeze(-1) * d
            n = torch.stack([p[:, 0] - s[idx, 0], p[:, 1] - s[idx, 1], torch.zeros_like(tb)], -1)
            n = torch.nn.functional.normalize(n, dim=-1)
            cands.append((tb, n, s[idx, 5:]))
        if self.discs.shape[0]:
            s = self.discs
            t = _disc_hits(o, d, s[:, 0], s[:, 1], s[:, 2], s[:, 3], s[:, 4], eps)
            tb, idx = t.min(-1)
            n = torch.zeros_like(o)
            n[:, 2] = 1.0
            cands.append((tb, n, s[idx, 5:]))
        if self.boxes.shape[0]:
            b = self.boxes
            t, nrm = _box_hits(o, d, b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4], b[:, 5], eps)
            tb, idx = t.min(-1)
            n = nrm[torch.arange(N, device=o.device), idx]
            zeros = torch.zeros_like(tb)
            attrs = torch.stack([zeros, zeros + 1, zeros, b[idx, 6], b[idx, 7]], -1)
            cands.append((tb, n, attrs))
        # table top (seen from above) and floor
        tab = self.table
        dz = d[:, 2]
        dz_safe = torch.where(dz.abs() < 1e-12, torch.full_like(dz, -1e-12), dz)
        for z, albedo, oid, bounded in (
            (0.0, tab.albedo, TABLE_ID, True),
            (tab.floor_z, tab.floor_albedo, FLOOR_ID, False),
        ):
            t = (z - o[:, 2]) / dz_safe
            px, py = o[:, 0] + t * d[:, 0], o[:, 1] + t * d[:, 1]
            ok = (t > eps) & (dz < 0)
            if bounded:
                ok = ok & (px >= tab.x_range[0]) & (px <= tab.x_range[1])
                ok = ok & (py >= tab.y_range[0]) & (py <= tab.y_range[1])
            tb = torch.where(ok, t, torch.full_like(t, _INF))
            n = torch.zeros_like(o)
            n[:, 2] = 1.0
            zeros = torch.zeros_like(t)
            alb = zeros + albedo
            if bounded and tab.texture > 0:
                alb = alb * (1 + tab.texture * _texture(tab.texture_kind, px, py))
            attrs = torch.stack([zeros, zeros + 1, zeros, alb, zeros + oid], -1)
            if bounded and self.patches.shape[0]:
                pt = self.patches
                c, s_ = torch.cos(pt[:, 4]), torch.sin(pt[:, 4])
                lx = c * (px[:, None] - pt[:, 0]) + s_ * (py[:, None] - pt[:, 1])
                ly = -s_ * (px[:, None] - pt[:, 0]) + c * (py[:, None] - pt[:, 1])
                inside = (lx.abs() <= pt[:, 2] / 2) & (ly.abs() <= pt[:, 3] / 2)
                any_in = inside.any(-1)
                first = inside.to(torch.int8).argmax(-1)
                attrs[:, 3] = torch.where(any_in, pt[first, 5], attrs[:, 3])
                attrs[:, 4] = torch.where(any_in, pt[first, 6], attrs[:, 4])
            cands.append((tb, n, attrs))
        if tab.wall_x is not None:  # a wall x = wall_x facing the camera, floor to 3 m up
            dx = d[:, 0]
            dx_safe = torch.where(dx.abs() < 1e-12, torch.full_like(dx, 1e-12), dx)
            t = (tab.wall_x - o[:, 0]) / dx_safe
            pz = o[:, 2] + t * d[:, 2]
            ok = (t > eps) & (dx > 0) & (pz >= tab.floor_z) & (pz <= tab.floor_z + 3.0)
            tb = torch.where(ok, t, torch.full_like(t, _INF))
            n = torch.zeros_like(o)
            n[:, 0] = -1.0
            zeros = torch.zeros_like(t)
            attrs = torch.stack(
                [zeros, zeros + 1, zeros, zeros + tab.wall_albedo, zeros + WALL_ID], -1
            )
            cands.append((tb, n, attrs))
        ts = torch.stack([c[0] for c in cands], -1)
        tbest, which = ts.min(-1)
        ar = torch.arange(N, device=o.device)
        normal = torch.stack([c[1] for c in cands], 1)[ar, which]
        attrs = torch.stack([c[2] for c in cands], 1)[ar, which]
        return tbest, normal, attrs


def _texture(kind: str, px: torch.Tensor, py: torch.Tensor) -> torch.Tensor:
    """Albedo modulation in [-1, 1] of the table at world points ``(px, py)`` (any shape)."""
    if kind == "checker":  # 6 cm squares
        return torch.sign(torch.sin(math.pi * px / 0.06) * torch.sin(math.pi * py / 0.06))
    if kind == "speckle":  # a smooth pseudo-random pattern, about 1-2 cm blobs
        a = torch.sin(px * 311.0 + 2.0 * torch.sin(py * 173.0))
        b = torch.sin(py * 257.0 + 2.0 * torch.sin(px * 199.0))
        return a * b
    return torch.sin(2 * math.pi * (px * 7.0 + 0.3 * torch.sin(py * 11.0)))  # wood


@dataclass
class _SubRays:
    """Per-sub-ray state of :meth:`ToFScene.trace`'s march, ``(N,)`` tensors (``(N, 3)`` for
    points and directions): where each ray is, what it has travelled through, and what it has
    collected (the opaque return ``amp``/``rng`` and the first glass surface's specular return
    ``spec``/``spec_range``)."""

    o: torch.Tensor
    d: torch.Tensor
    s_geo: torch.Tensor  # geometric path length so far
    s_opt: torch.Tensor  # optical path length so far
    absorb: torch.Tensor  # integrated absorption coefficient x length
    glass_len: torch.Tensor
    trans: torch.Tensor  # Fresnel transmittance product
    inside: torch.Tensor  # bool: inside glass
    ior_cur: torch.Tensor
    alpha_cur: torch.Tensor
    first_id: torch.Tensor
    first_pt: torch.Tensor
    spec: torch.Tensor
    spec_range: torch.Tensor
    amp: torch.Tensor
    rng: torch.Tensor
    crossed: torch.Tensor  # bool: has met a glass surface
    adv: torch.Tensor  # origin advance after an interface (counted in the path)

    @property
    def n(self) -> int:
        return self.o.shape[0]

    @classmethod
    def start(cls, o: torch.Tensor, d: torch.Tensor) -> _SubRays:
        N, dtype, device = o.shape[0], o.dtype, o.device
        zeros = torch.zeros(N, dtype=dtype, device=device)
        return cls(
            o=o,
            d=d,
            s_geo=zeros.clone(),
            s_opt=zeros.clone(),
            absorb=zeros.clone(),
            glass_len=zeros.clone(),
            trans=torch.ones_like(zeros),
            inside=torch.zeros(N, dtype=torch.bool, device=device),
            ior_cur=torch.ones_like(zeros),
            alpha_cur=zeros.clone(),
            first_id=torch.full((N,), NONE_ID, dtype=torch.long, device=device),
            first_pt=torch.full((N, 3), float("nan"), dtype=dtype, device=device),
            spec=zeros.clone(),
            spec_range=zeros.clone(),
            amp=zeros.clone(),
            rng=torch.full_like(zeros, float("nan")),
            crossed=torch.zeros(N, dtype=torch.bool, device=device),
            adv=torch.zeros_like(zeros),
        )

    def travel(self, alive, oa, da, t, miss, attrs, first: bool) -> torch.Tensor:
        """Book the segment just travelled by the ``alive`` rays; returns the hit points."""
        tt = torch.where(miss, torch.zeros_like(t), t)
        p = oa + tt.unsqueeze(-1) * da
        tt = torch.where(miss, tt, tt + self.adv[alive])
        ins = self.inside[alive]
        self.s_geo[alive] += tt
        self.s_opt[alive] += tt * torch.where(ins, self.ior_cur[alive], torch.ones_like(tt))
        self.absorb[alive] += tt * torch.where(ins, self.alpha_cur[alive], torch.zeros_like(tt))
        self.glass_len[alive] += torch.where(ins, tt, torch.zeros_like(tt))
        if first:
            self.first_id[alive] = torch.where(
                miss, self.first_id[alive], attrs[:, 4].round().long()
            )
            self.first_pt[alive] = torch.where(miss.unsqueeze(-1), self.first_pt[alive], p)
        return p

    def end_on_opaque(self, alive, end, cos, attrs, sen) -> None:
        """Opaque hits end the sub-ray: its diffuse return, attenuated both ways."""
        idx = alive[end]
        if idx.numel():
            tr = self.trans[idx] * torch.exp(-self.absorb[idx])
            dist = self.s_geo[idx].clamp_min(1e-3)
            self.amp[idx] = sen.amplitude_scale * attrs[end, 3] * cos[end] / dist**2 * tr**2
            self.rng[idx] = self.s_opt[idx]

    def cross_glass(self, idx_g, da, n, p, cos, attrs, sen) -> torch.Tensor:
        """Glass hits: Fresnel, the specular return (first glass surface only), refraction.
        Returns the rays still alive."""
        if not idx_g.numel():
            return idx_g
        ins_g = self.inside[idx_g]
        ior = attrs[:, 1]
        eta = torch.where(ins_g, ior, 1.0 / ior)
        Ft = fresnel_transmittance(cos, eta)
        new = ~self.crossed[idx_g]
        if bool(new.any()):
            ng = idx_g[new]
            dist = self.s_geo[ng].clamp_min(1e-3)
            c1 = cos[new]
            self.spec[ng] = (
                sen.amplitude_scale
                * sen.specular_ks
                * (1 - Ft[new])
                * c1**sen.specular_shininess
                / dist**2
            )
            self.spec_range[ng] = self.s_opt[ng]
            self.crossed[ng] = True
        d_new, tir = refract(da, n, eta)
        self.trans[idx_g] *= torch.where(tir, torch.ones_like(Ft), Ft)
        now_inside = ins_g ^ ~tir
        self.inside[idx_g] = now_inside
        self.ior_cur[idx_g] = torch.where(now_inside, ior, torch.ones_like(ior))
        self.alpha_cur[idx_g] = torch.where(now_inside, attrs[:, 2], torch.zeros_like(ior))
        self.o[idx_g] = p + 1e-5 * d_new
        self.adv[idx_g] = 1e-5
        self.d[idx_g] = d_new
        return idx_g

    def result(self, T_world_cam: torch.Tensor) -> dict[str, torch.Tensor]:
        """The per-sub-ray outputs of :meth:`ToFScene.trace`, flat ``(N, ...)``."""
        # one-pass transmittance of the rays that reached an opaque surface
        trans, crossed = self.trans, self.crossed
        tr1 = torch.where(
            torch.isfinite(self.rng), trans * torch.exp(-self.absorb), torch.zeros_like(trans)
        )
        total = self.amp + self.spec
        rng_mix = torch.where(
            total > 0,
            (self.amp * torch.nan_to_num(self.rng) + self.spec * self.spec_range)
            / total.clamp_min(1e-30),
            torch.full_like(total, float("nan")),
        )
        return {
            "amplitude": total,
            "range": rng_mix,
            "object_id": self.first_id,
            "crossed_glass": crossed,
            "transmittance": torch.where(crossed, tr1, torch.ones_like(tr1)),
            "glass_length": self.glass_len,
            "first_point": transform_points(se3_inverse(T_world_cam), self.first_pt),
        }


# ---------------------------------------------------------------------------------- artefacts
def _gauss_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of ``(H, W)`` with replicated borders (dtype/device of ``x``)."""
    r = max(int(math.ceil(3 * sigma)), 1)
    k = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (k / sigma) ** 2)
    k = k / k.sum()
    y = x[None, None]
    y = torch.nn.functional.pad(y, (r, r, 0, 0), mode="replicate")
    y = torch.nn.functional.conv2d(y, k.view(1, 1, 1, -1))
    y = torch.nn.functional.pad(y, (0, 0, r, r), mode="replicate")
    y = torch.nn.functional.conv2d(y, k.view(1, 1, -1, 1))
    return y[0, 0]


def _multipath(
    amp: torch.Tensor, rng: torch.Tensor, sen: ToFSensorModel
) -> tuple[torch.Tensor, torch.Tensor]:
    """Indirect light from nearby surfaces, ``(H, W)`` amplitude and range in, the same out.

    Every pixel also receives ``multipath`` times the light returned by its image neighbourhood
    (a Gaussian of ``multipath_sigma`` px: the surfaces near the point it sees), arriving over a
    longer path (the neighbourhood's mean range plus ``multipath_delay``); the sensor mixes the
    two returns by amplitude (phase mixing, linearised). Glass shadows get lighter and their
    range is pulled longer; the floor next to a bright table edge gets the table's light."""
    ok = torch.isfinite(rng) & (amp > 0)
    a = torch.where(ok, amp, torch.zeros_like(amp))
    ar = torch.where(ok, amp * rng, torch.zeros_like(amp))
    a_n = _gauss_blur(a, sen.multipath_sigma)
    r_n = _gauss_blur(ar, sen.multipath_sigma) / a_n.clamp_min(1e-12) + sen.multipath_delay
    a_ind = sen.multipath * a_n
    tot = a + a_ind
    r_mix = (a * torch.nan_to_num(rng) + a_ind * r_n) / tot.clamp_min(1e-30)
    return torch.where(ok, tot, amp), torch.where(ok, r_mix, rng)


def _flying_pixels(
    rng: torch.Tensor, sen: ToFSensorModel, generator: torch.Generator
) -> torch.Tensor:
    """Pixels at depth edges (3x3 range spread above ``flying_edge``) report, with probability
    ``flying_pixels``, a range drawn uniformly between their neighbourhood's extremes (a pixel
    that straddles the edge mixes the two surfaces)."""
    x = rng[None, None]
    big = torch.nan_to_num(x, nan=-1e3)
    small = torch.nan_to_num(x, nan=1e3)
    hi = torch.nn.functional.max_pool2d(big, 3, 1, 1)[0, 0]
    lo = -torch.nn.functional.max_pool2d(-small, 3, 1, 1)[0, 0]
    spread = hi - lo
    edge = torch.isfinite(rng) & (spread > sen.flying_edge) & (spread < 100)
    u = torch.rand(rng.shape, generator=generator, dtype=torch.float64).to(rng)
    f = torch.rand(rng.shape, generator=generator, dtype=torch.float64).to(rng)
    fly = edge & (u < sen.flying_pixels)
    return torch.where(fly, lo + f * spread, rng)


# ---------------------------------------------------------------------------------- the scene
@dataclass
class ToFScene:
    """A table scene for the ToF simulator; :meth:`render` gives one view's frame and truth."""

    table: Table = field(default_factory=Table)
    objects: list[SceneObject] = field(default_factory=list)
    sensor: ToFSensorModel = field(default_factory=ToFSensorModel)
    name: str = "tof_scene"

    def camera(self, T_world_cam: torch.Tensor) -> PinholeCamera:
        check_shape(T_world_cam, "4 4", "T_world_cam")
        K = self.sensor.K(T_world_cam.dtype, T_world_cam.device)
        return PinholeCamera(K, T_world_cam, self.sensor.width, self.sensor.height)

    def trace(
        self, T_world_cam: torch.Tensor, supersample: int = 2, max_steps: int = 14
    ) -> dict[str, torch.Tensor]:
        """Noise-free per-sub-ray transport for one view (see the module docstring).

        Returns a dict of tensors with leading shape ``(H, W, S)``: ``amplitude``, ``range``
        (optical, NaN where nothing is met), ``object_id`` (first thing met), ``transmittance``,
        ``glass_length``, ``first_point`` (world, ``(H, W, S, 3)``).
        """
        cam = self.camera(T_world_cam)
        offsets = stratified_offsets(supersample, dtype=cam.dtype, device=cam.device)
        o, d = cam.pixel_rays(offsets)
        H, W, S = cam.height, cam.width, offsets.shape[0]
        rays = _SubRays.start(o.reshape(-1, 3).clone(), d.reshape(-1, 3).clone())
        geo = _Geometry(self, cam.dtype, cam.device)
        alive = torch.arange(rays.n, device=cam.device)
        for step in range(max_steps):
            if alive.numel() == 0:
                break
            oa, da = rays.o[alive], rays.d[alive]
            t, n, attrs = geo.nearest(oa, da)
            miss = ~torch.isfinite(t)
            p = rays.travel(alive, oa, da, t, miss, attrs, first=step == 0)
            cos = (-(da * n).sum(-1)).abs().clamp(0.0, 1.0)
            is_glass = attrs[:, 0] > 0.5
            rays.end_on_opaque(alive, ~miss & ~is_glass, cos, attrs, self.sensor)
            g = ~miss & is_glass
            alive = rays.cross_glass(alive[g], da[g], n[g], p[g], cos[g], attrs[g], self.sensor)
        out = rays.result(T_world_cam)
        return {k: v.reshape(H, W, S, *v.shape[1:]) for k, v in out.items()}

    def render(
        self,
        T_world_cam: torch.Tensor,
        seed: int | None = 0,
        generator: torch.Generator | None = None,
        noise: bool = True,
        supersample: int = 2,
    ) -> tuple[ToFFrame, ToFGroundTruth]:
        """Render one view: the sensor's :class:`ToFFrame` and the :class:`ToFGroundTruth`.

        Args:
            T_world_cam: ``(4, 4)`` camera pose; its dtype/device are used throughout.
            seed: noise seed (used when ``generator`` is None).
            generator: a CPU ``torch.Generator`` for the noise.
            noise: add sensor noise.
            supersample: sub-rays per pixel side.
        """
        tr = self.trace(T_world_cam, supersample=supersample)
        cam = self.camera(T_world_cam)
        dtype, device = cam.dtype, cam.device
        sen = self.sensor
        a_s, r_s = tr["amplitude"], tr["range"]
        amp = a_s.mean(-1)
        has = torch.isfinite(r_s) & (a_s > 0)
        wsum = (a_s * has).sum(-1)
        rng = (a_s * torch.nan_to_num(r_s)).sum(-1) / wsum.clamp_min(1e-30)
        rng = torch.where(wsum > 0, rng, torch.full_like(rng, float("nan")))
        if sen.multipath > 0:
            amp, rng = _multipath(amp, rng, sen)
        d_cam = cam.pixels_to_camera_directions(cam.pixel_grid().reshape(1, -1, 2))[0]
        d_unit = torch.nn.functional.normalize(d_cam, dim=-1).reshape(cam.height, cam.width, 3)
        clean_points = rng.unsqueeze(-1) * d_unit
        if noise:
            if generator is None:
                generator = torch.Generator().manual_seed(0 if seed is None else int(seed))
            na = torch.randn(amp.shape, generator=generator, dtype=torch.float64).to(
                dtype=dtype, device=device
            )
            nr = torch.randn(amp.shape, generator=generator, dtype=torch.float64).to(
                dtype=dtype, device=device
            )
            amp_n = (amp + sen.amp_noise * sen.amplitude_scale * na).clamp_min(0.0)
            sigma_r = sen.range_noise * torch.sqrt(sen.a_ref / amp.clamp_min(sen.a_min))
            rng_n = rng + sigma_r * nr
            if sen.flying_pixels > 0:
                rng_n = _flying_pixels(rng_n, sen, generator)
        else:
            amp_n, rng_n = amp, rng
        valid = torch.isfinite(rng_n) & (amp >= sen.a_min) & (rng_n > 0) & (rng_n < sen.max_range)
        points = torch.where(
            valid.unsqueeze(-1), rng_n.unsqueeze(-1) * d_unit, torch.full_like(d_unit, float("nan"))
        )
        depth = points[..., 2]
        frame = ToFFrame(
            amplitude=amp_n.clamp(max=1.0),
            depth=depth,
            points=points,
            K=sen.K(dtype, device),
            meta={"sensor": "sim-sr4000", "scene": self.name},
        )
        ids = tr["object_id"]
        object_id = torch.mode(ids, dim=-1).values
        gt = ToFGroundTruth(
            object_id=object_id,
            glass_fraction=tr["crossed_glass"].to(dtype).mean(-1),
            transmittance=tr["transmittance"].mean(-1),
            glass_length=tr["glass_length"].mean(-1),
            true_points=tr["first_point"][:, :, 0],
            clean_points=clean_points,
            T_world_cam=T_world_cam,
        )
        return frame, gt

    def render_pair(
        self,
        T_world_cam1: torch.Tensor,
        T_world_cam2: torch.Tensor,
        seed: int = 0,
        noise: bool = True,
        supersample: int = 2,
    ) -> tuple[ToFFrame, ToFFrame, torch.Tensor, ToFGroundTruth, ToFGroundTruth]:
        """Two views and their relative pose ``T_view1_view2 = inv(T_world_cam1) @ T_world_cam2``."""
        g = torch.Generator().manual_seed(int(seed))
        f1, g1 = self.render(T_world_cam1, generator=g, noise=noise, supersample=supersample)
        f2, g2 = self.render(T_world_cam2, generator=g, noise=noise, supersample=supersample)
        return f1, f2, se3_inverse(T_world_cam1) @ T_world_cam2, g1, g2


# ---------------------------------------------------------------------------------- robot views
def robot_views(
    target: tuple[float, float, float] = (0.75, 0.0, 0.0),
    distance: float = 0.65,
    height: float = 0.5,
    lateral: float = 0.25,
    azimuth: float = 0.0,
    dtype=torch.float32,
    device=None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Two camera poses ``(4, 4)`` of a robot that looks at ``target`` from ``distance``
    (horizontal) and ``height`` above the table, then moves sideways by ``lateral`` metres and
    turns to look at the same target again (the paper's second view)."""
    tgt = torch.tensor(target, dtype=dtype, device=device)
    ca, sa = math.cos(azimuth), math.sin(azimuth)
    back = torch.tensor([-ca, -sa, 0.0], dtype=dtype, device=device)
    side = torch.tensor([-sa, ca, 0.0], dtype=dtype, device=device)
    eye1 = tgt + distance * back + torch.tensor([0.0, 0.0, height], dtype=dtype, device=device)
    eye2 = eye1 + lateral * side
    return look_at(eye1, tgt), look_at(eye2, tgt)


# ---------------------------------------------------------------------------------- random scenes
_TRANSPARENT_KINDS = ("glass", "wine_glass", "plastic_mug")
_OPAQUE_KINDS = ("cup", "thermos", "box", "patch")


def _make(kind: str, center, rng: np.random.Generator) -> SceneObject:
    u = rng.uniform
    if kind == "glass":
        return drinking_glass(
            center,
            radius=u(0.03, 0.04),
            height=u(0.09, 0.14),
            wall=u(0.0015, 0.0025),
            absorption=u(30, 60),
        )
    if kind == "wine_glass":
        return wine_glass(
            center, bowl_radius=u(0.034, 0.042), height=u(0.15, 0.19), absorption=u(35, 60)
        )
    if kind == "plastic_mug":
        return plastic_mug(
            center, radius=u(0.038, 0.048), height=u(0.08, 0.11), absorption=u(25, 45)
        )
    if kind == "plastic_cup":
        return plastic_cup(
            center,
            radius=u(0.035, 0.045),
            height=u(0.09, 0.13),
            wall=u(0.0006, 0.0012),
            absorption=u(5, 20),
        )
    if kind == "cup":
        return cup(center, radius=u(0.035, 0.045), height=u(0.08, 0.11), albedo=u(0.4, 0.9))
    if kind == "thermos":
        return thermos(center, radius=u(0.045, 0.055), height=u(0.22, 0.3), albedo=u(0.04, 0.1))
    if kind == "box":
        return tea_box(
            center,
            size=(u(0.08, 0.14), u(0.05, 0.08), u(0.06, 0.12)),
            yaw=u(-1.0, 1.0),
            albedo=u(0.15, 0.6),
        )
    if kind == "patch":
        return dark_patch(
            center, size=(u(0.05, 0.1), u(0.04, 0.08)), yaw=u(-1.0, 1.0), albedo=u(0.05, 0.2)
        )
    raise FormatError(
        f"ToF scene: expected an object kind in {_TRANSPARENT_KINDS + _OPAQUE_KINDS}, found {kind!r}"
    )


def random_scene(
    seed: int,
    table: str = "bright",
    n_objects: int | None = None,
    kinds: list[str] | None = None,
    transparent_fraction: float = 0.7,
) -> tuple[ToFScene, dict[str, Any]]:
    """A random table scene with 1-3 objects and a random robot motion.

    Objects are placed in a band in front of the first camera, at least 4 cm apart (surface to
    surface). Returns the scene and ``views``: a dict with the two poses' parameters
    (``target``, ``distance``, ``height``, ``lateral``) for :func:`robot_views`.
    """
    rng = np.random.default_rng(seed)
    if n_objects is None:
        n_objects = int(rng.integers(1, 4))
    if kinds is None:
        kinds = [
            str(rng.choice(_TRANSPARENT_KINDS))
            if rng.uniform() < transparent_fraction
            else str(rng.choice(_OPAQUE_KINDS))
            for _ in range(n_objects)
        ]
    if table == "bright":
        tab = Table(albedo=float(rng.uniform(0.55, 0.85)), texture=float(rng.uniform(0.0, 0.08)))
    elif table == "dark":
        tab = Table(albedo=float(rng.uniform(0.18, 0.3)), texture=0.0)
    else:
        raise FormatError(f"ToF scene: expected table 'bright' or 'dark', found {table!r}")
    target_x = 0.75
    objs: list[SceneObject] = []
    placed: list[tuple[float, float, float]] = []
    for kind in kinds:
        for _ in range(200):
            c = (float(target_x + rng.uniform(-0.1, 0.12)), float(rng.uniform(-0.17, 0.17)))
            o = _make(kind, c, rng)
            r = getattr(o, "radius", None) or 0.5 * math.hypot(*o.size[:2])
            if all(math.hypot(c[0] - x, c[1] - y) > r + rr + 0.04 for x, y, rr in placed):
                placed.append((c[0], c[1], r))
                objs.append(o)
                break
    lateral = float(rng.uniform(0.18, 0.3)) * (1 if rng.uniform() < 0.5 else -1)
    views = {
        "target": (target_x, float(rng.uniform(-0.03, 0.03)), 0.0),
        "distance": float(rng.uniform(0.55, 0.7)),
        "height": float(rng.uniform(0.45, 0.55)),
        "lateral": lateral,
    }
    return ToFScene(table=tab, objects=objs, name=f"random_{table}_{seed}"), views


# ---------------------------------------------------------------------------------- scene families
_ALBEDO_LEVELS = {"bright": (0.55, 0.85), "mid": (0.3, 0.5), "dark": (0.08, 0.2)}


@dataclass(frozen=True)
class SceneFamily:
    """A parameterised family of table scenes as a robot meets them (see :func:`family_scene`).

    Ranges are ``(low, high)`` of uniform draws; probabilities are per scene (``clutter``: per
    opaque object). Albedo levels: bright 0.55-0.85, mid 0.3-0.5, dark 0.08-0.2.
    """

    name: str
    albedos: tuple[str, ...] = ("bright", "mid", "dark")
    textures: tuple[str, ...] = ("none", "wood", "checker", "speckle")
    texture: tuple[float, float] = (0.05, 0.2)
    table_edge: float = 0.5  # the table's far edge lies inside the view
    wall: float = 0.3  # a wall behind the table (and the floor between)
    wall_gap: tuple[float, float] = (0.15, 0.6)  # m from the table edge to the wall
    n_objects: tuple[int, int] = (1, 3)
    transparent_kinds: tuple[str, ...] = ("glass", "wine_glass", "plastic_mug", "plastic_cup")
    opaque_kinds: tuple[str, ...] = ("cup", "thermos", "box", "patch")
    transparent_fraction: float = 0.55
    clutter: float = 0.3  # an opaque object touches a glass or stands right behind it
    mixed: bool = False  # at least one transparent and one opaque object
    multipath: tuple[float, float] = (0.02, 0.06)
    flying_pixels: tuple[float, float] = (0.3, 0.7)
    range_noise: tuple[float, float] = (0.004, 0.007)
    azimuth: float = 0.3  # rad, |robot heading| drawn up to this


FAMILIES: dict[str, SceneFamily] = {
    f.name: f
    for f in (
        SceneFamily("edge", table_edge=1.0, wall=0.5),
        SceneFamily("dark", albedos=("dark",), textures=("none", "speckle"), table_edge=0.5),
        SceneFamily(
            "textured",
            albedos=("bright", "mid"),
            textures=("wood", "checker", "speckle"),
            texture=(0.1, 0.3),
            table_edge=0.3,
        ),
        SceneFamily(
            "clutter",
            n_objects=(2, 4),
            opaque_kinds=("cup", "thermos", "box"),
            clutter=0.9,
            transparent_fraction=0.5,
            mixed=True,
        ),
        SceneFamily(
            "plastic",
            transparent_kinds=("plastic_mug", "plastic_cup"),
            transparent_fraction=0.7,
        ),
        SceneFamily(
            "multipath",
            wall=1.0,
            table_edge=1.0,
            wall_gap=(0.03, 0.2),
            multipath=(0.08, 0.15),
            flying_pixels=(0.7, 1.0),
            range_noise=(0.006, 0.01),
        ),
    )
}


def _radius_of(o: SceneObject) -> float:
    return getattr(o, "radius", None) or 0.5 * math.hypot(*o.size[:2])


def family_scene(family: str | SceneFamily, seed: int) -> tuple[ToFScene, dict[str, Any]]:
    """A random scene of a family (:data:`FAMILIES`: ``edge``, ``dark``, ``textured``,
    ``clutter``, ``plastic``, ``multipath``) and its robot views.

    Unlike :func:`random_scene` (a table that fills the view, objects 4 cm apart, an ideal
    sensor) the table may end inside the view (floor and a wall behind it visible), has one of
    three albedo levels and a texture, opaque objects may touch a glass or stand right behind it
    along the first camera's line of sight (they overlap in the image), and the sensor has
    multipath, flying pixels at depth edges and more range noise. Everything is drawn from
    ``seed``. Returns the scene and the keyword arguments of :func:`robot_views`.
    """
    if isinstance(family, str) and family not in FAMILIES:
        raise FormatError(f"ToF family: expected one of {sorted(FAMILIES)}, found {family!r}")
    fam = FAMILIES[family] if isinstance(family, str) else family
    rng = np.random.default_rng([seed, sum(map(ord, fam.name))])
    u = rng.uniform
    level = str(rng.choice(fam.albedos))
    tex_kind = str(rng.choice(fam.textures))
    target_x, target_y = 0.75, float(u(-0.03, 0.03))
    x_max = 2.2
    if u() < fam.table_edge:
        x_max = target_x + float(u(0.2, 0.42))
    wall_x = None
    if x_max < 2.0 and u() < fam.wall:
        wall_x = x_max + float(u(*fam.wall_gap))
    table = Table(
        albedo=float(u(*_ALBEDO_LEVELS[level])),
        x_range=(0.2, x_max),
        floor_albedo=float(u(0.1, 0.5)),
        texture=0.0 if tex_kind == "none" else float(u(*fam.texture)),
        texture_kind="wood" if tex_kind == "none" else tex_kind,
        wall_x=wall_x,
        wall_albedo=float(u(0.2, 0.8)),
    )
    azimuth = float(u(-fam.azimuth, fam.azimuth))
    distance = float(u(0.55, 0.7))
    eye = (target_x - distance * math.cos(azimuth), target_y - distance * math.sin(azimuth))
    n = int(rng.integers(fam.n_objects[0], fam.n_objects[1] + 1))
    kinds = [
        ("t", str(rng.choice(fam.transparent_kinds)))
        if u() < fam.transparent_fraction
        else ("o", str(rng.choice(fam.opaque_kinds)))
        for _ in range(n)
    ]
    if fam.mixed:
        kinds[0] = ("t", str(rng.choice(fam.transparent_kinds)))
        kinds[1] = ("o", str(rng.choice(fam.opaque_kinds)))
    kinds.sort(key=lambda k: k[0] != "t")  # glasses first, so clutter can lean on them
    objs: list[SceneObject] = []
    placed: list[tuple[float, float, float, bool]] = []
    x_hi = min(target_x + 0.12, x_max - 0.06)
    for tag, kind in kinds:
        glasses = [p for p in placed if p[3]]
        for attempt in range(200):
            if tag == "o" and kind != "patch" and glasses and u() < fam.clutter and attempt < 50:
                gx, gy, gr, _ = glasses[int(rng.integers(len(glasses)))]
                o = _make(kind, (0.0, 0.0), rng)
                r = _radius_of(o)
                if u() < 0.5:  # behind the glass along the line of sight: overlap in the image
                    ang = math.atan2(gy - eye[1], gx - eye[0]) + float(u(-0.4, 0.4))
                else:  # beside it, touching
                    ang = float(u(-math.pi, math.pi))
                dist = gr + r + float(u(0.0, 0.012))
                c = (gx + dist * math.cos(ang), gy + dist * math.sin(ang))
                o.center = c
                gap = 0.0
            else:
                c = (float(u(target_x - 0.1, x_hi)), float(u(-0.17, 0.17)))
                o = _make(kind, c, rng)
                r = _radius_of(o)
                gap = 0.03
            if c[0] + r > x_max - 0.005:
                continue
            if all(math.hypot(c[0] - x, c[1] - y) >= r + rr + gap for x, y, rr, _ in placed):
                placed.append((c[0], c[1], r, tag == "t"))
                objs.append(o)
                break
    sensor = ToFSensorModel(
        multipath=float(u(*fam.multipath)),
        flying_pixels=float(u(*fam.flying_pixels)),
        range_noise=float(u(*fam.range_noise)),
    )
    lateral = float(u(0.18, 0.3)) * (1 if u() < 0.5 else -1)
    views = {
        "target": (target_x, target_y, 0.0),
        "distance": distance,
        "height": float(u(0.42, 0.58)),
        "lateral": lateral,
        "azimuth": azimuth,
    }
    scene = ToFScene(table=table, objects=objs, sensor=sensor, name=f"{fam.name}_{level}_{seed}")
    return scene, views


# ---------------------------------------------------------------------------------- YAML scenes
_FACTORIES = {
    "glass": drinking_glass,
    "plastic_cup": plastic_cup,
    "wine_glass": wine_glass,
    "plastic_mug": plastic_mug,
    "cup": cup,
    "thermos": thermos,
    "box": tea_box,
    "patch": dark_patch,
}


@dataclass
class ToFViewSettings(Settings):
    """The robot's two views of a ToF scene file (the arguments of :func:`robot_views`)."""

    target: tuple[float, float, float] = setting((0.75, 0.0, 0.0), "world point both views see")
    distance: float = setting(0.65, "m, horizontal distance of view 1 from the target", gt=0)
    height: float = setting(0.5, "m, camera height above the table")
    lateral: float = setting(0.25, "m, sideways move from view 1 to view 2")
    azimuth: float = setting(0.0, "rad, direction of view 1 about the vertical")


@dataclass
class ToFSceneFile(Settings):
    """The layout of a ToF scene YAML (``configs/tof/example_scene.yaml``)."""

    name: str = setting("tof_scene", "scene name")
    table: Table = setting(doc="the table", default_factory=Table)
    objects: list[dict[str, Any]] = setting(
        doc=f"objects: ``{{kind, center: [x, y], ...kind args}}``, kind one of {sorted(_FACTORIES)}",
        default_factory=list,
    )
    views: dict[str, Any] = setting(
        doc="the robot views (fields of :class:`ToFViewSettings`)", default_factory=dict
    )


def scene_from_dict(doc: dict[str, Any], where: str = "scene") -> tuple[ToFScene, dict[str, Any]]:
    """Build a scene from a dict (the YAML layout of ``configs/tof/example_scene.yaml``).

    Layout (:class:`ToFSceneFile`): ``name``, ``table: {albedo, texture, ...}``,
    ``objects: [{kind, center: [x, y], ...kind args}]``,
    ``views: {target, distance, height, lateral, azimuth}``. Returns the scene and the views
    given in the file (keyword arguments of :func:`robot_views`).

    Raises:
        FormatError: naming ``where`` and the field, for an unknown or ill-typed field.
    """
    if not isinstance(doc, dict):
        raise FormatError(f"{where}: expected a mapping, found {type(doc).__name__}")
    f = ToFSceneFile.from_dict(doc, where)
    objs: list[SceneObject] = []
    for i, od in enumerate(f.objects):
        od = dict(od)
        kind = od.pop("kind", None)
        if kind not in _FACTORIES:
            raise FormatError(
                f"{where}: objects[{i}].kind: expected one of {sorted(_FACTORIES)}, found {kind!r}"
            )
        objs.append(checked_call(_FACTORIES[kind], od, f"{where}: objects[{i}] ({kind})"))
    given = ToFViewSettings.from_dict(f.views, f"{where}: views")
    views = {k: getattr(given, k) for k in f.views}
    return ToFScene(table=f.table, objects=objs, name=f.name), views


def load_tof_scene(path: str | os.PathLike) -> tuple[ToFScene, dict[str, Any]]:
    """Read a ToF scene YAML (see :func:`scene_from_dict`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ToF scene {path}: no such file")
    return scene_from_dict(load_yaml(path, "ToF scene"), where=f"ToF scene {path}")


__all__ = [
    "ToFSensorModel",
    "Table",
    "GlassPart",
    "TransparentObject",
    "OpaqueCylinder",
    "OpaqueBox",
    "FlatPatch",
    "ToFScene",
    "ToFGroundTruth",
    "drinking_glass",
    "wine_glass",
    "plastic_mug",
    "plastic_cup",
    "cup",
    "thermos",
    "tea_box",
    "dark_patch",
    "robot_views",
    "random_scene",
    "SceneFamily",
    "FAMILIES",
    "family_scene",
    "scene_from_dict",
    "load_tof_scene",
    "ToFSceneFile",
    "ToFViewSettings",
    "TABLE_ID",
    "FLOOR_ID",
    "WALL_ID",
    "NONE_ID",
]
