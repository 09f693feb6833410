"""Scenes and rigs of the virtual lab, loaded from YAML (docs/virtual_lab.md lists every field).

A :class:`Scene` is a :class:`Rig` (pinhole cameras, a monitor with one or more positions, an
optional turntable) plus transparent objects, optional opaque objects and the imaging terms
(ambient light, noise, supersampling, TIR policy). ``Scene.trace(...)`` returns a
:class:`~torchrecon.sim.tracer.TraceResult` with the ground truth of one view, from which any
monitor image can be rendered.

Units are metres and radians everywhere.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch

from torchrecon.config import (
    convert,
    deep_merge,
    describe_type,
    load_yaml_mapping,
    override_paths,
)
from torchrecon.errors import FormatError, ShapeError
from torchrecon.geometry.cameras import PinholeCamera, stratified_offsets
from torchrecon.geometry.transforms import look_at, transform_points
from torchrecon.geometry.turntable import TurntableAxis
from torchrecon.shape_check import check_shape
from torchrecon.sim import shapes as S
from torchrecon.sim.tracer import FootprintTrace, TraceResult, trace_rays


# ============================================================================ rig parts
@dataclass
class Monitor:
    """An emissive rectangle of ``n_rows x n_cols`` pixels.

    Monitor frame: origin at the centre of the screen, +x along increasing column, +y along
    increasing row (down the screen), +z = x cross y pointing away from the viewer; the light
    leaves toward -z. Pixel (row, col) has its centre at integer coordinates; the active area is
    ``[-0.5, n_rows - 0.5] x [-0.5, n_cols - 0.5]``.

    Attributes:
        n_rows, n_cols: resolution.
        width_m, height_m: physical size of the active area (m).
        T_world_monitor: (4, 4) monitor-to-world pose.
        gamma: emitted = brightness * value ** gamma for a display value in [0, 1].
        brightness: emitted radiance of a white pixel (linear camera units).
    """

    n_rows: int
    n_cols: int
    width_m: float
    height_m: float
    T_world_monitor: torch.Tensor
    gamma: float = 2.2
    brightness: float = 1.0

    def __post_init__(self) -> None:
        self.T_world_monitor = torch.as_tensor(self.T_world_monitor, dtype=torch.float64)
        check_shape(self.T_world_monitor, "4 4", "Monitor.T_world_monitor")
        if int(self.n_rows) < 1 or int(self.n_cols) < 1:
            raise ShapeError(
                f"Monitor: expected n_rows, n_cols >= 1, found {self.n_rows}x{self.n_cols}"
            )
        if not (self.width_m > 0 and self.height_m > 0):
            raise ShapeError(
                f"Monitor: expected a positive size, found {self.width_m} x {self.height_m} m"
            )
        self.n_rows, self.n_cols = int(self.n_rows), int(self.n_cols)
        self.width_m, self.height_m = float(self.width_m), float(self.height_m)
        self.gamma, self.brightness = float(self.gamma), float(self.brightness)

    @property
    def pixel_pitch(self) -> tuple[float, float]:
        """(pitch along rows = height_m / n_rows, pitch along cols = width_m / n_cols), metres."""
        return self.height_m / self.n_rows, self.width_m / self.n_cols

    @property
    def normal(self) -> torch.Tensor:
        """(3,) the monitor's +z axis in world coordinates (pointing away from the viewer)."""
        return self.T_world_monitor[:3, 2].clone()

    def moved(self, T_world_monitor: torch.Tensor) -> Monitor:
        """The same monitor at another pose."""
        return Monitor(
            self.n_rows,
            self.n_cols,
            self.width_m,
            self.height_m,
            T_world_monitor,
            self.gamma,
            self.brightness,
        )

    def emitted(self, values: torch.Tensor) -> torch.Tensor:
        """Linear emitted radiance ``brightness * clamp(values, 0, 1) ** gamma``, same shape."""
        return self.brightness * values.clamp(0.0, 1.0) ** self.gamma

    def pixel_to_world(self, rc: torch.Tensor) -> torch.Tensor:
        """World points ``(*, 3)`` of continuous monitor coordinates ``rc (*, 2)`` (row, col)."""
        check_shape(rc, "* 2", "rc")
        T = self.T_world_monitor.to(dtype=rc.dtype, device=rc.device)
        pr, pc = self.pixel_pitch
        x = (rc[..., 1] - (self.n_cols - 1) / 2.0) * pc
        y = (rc[..., 0] - (self.n_rows - 1) / 2.0) * pr
        p = torch.stack([x, y, torch.zeros_like(x)], -1)
        return p @ T[:3, :3].T + T[:3, 3]

    def world_to_pixel(self, p: torch.Tensor) -> torch.Tensor:
        """Continuous (row, col) ``(*, 2)`` of world points ``p (*, 3)`` projected onto the
        monitor plane along its normal."""
        check_shape(p, "* 3", "p")
        T = self.T_world_monitor.to(dtype=p.dtype, device=p.device)
        pm = (p - T[:3, 3]) @ T[:3, :3]
        pr, pc = self.pixel_pitch
        col = pm[..., 0] / pc + (self.n_cols - 1) / 2.0
        row = pm[..., 1] / pr + (self.n_rows - 1) / 2.0
        return torch.stack([row, col], -1)

    def in_active_area(self, rc: torch.Tensor) -> torch.Tensor:
        """``(*)`` bool: ``rc (*, 2)`` lies on the screen's active area."""
        return (
            (rc[..., 0] >= -0.5)
            & (rc[..., 0] <= self.n_rows - 0.5)
            & (rc[..., 1] >= -0.5)
            & (rc[..., 1] <= self.n_cols - 0.5)
        )


@dataclass
class Turntable:
    """The object rotates about the line through ``axis_point`` (3,) along ``axis_dir`` (3,)
    by each of ``angles`` (radians). The model and its sign are those of
    :class:`~torchrecon.geometry.turntable.TurntableAxis` (:attr:`axis`): right-handed about
    ``axis_dir``, a positive angle turns the object counter-clockwise seen from the tip of
    ``axis_dir``."""

    axis_point: torch.Tensor
    axis_dir: torch.Tensor
    angles: list[float]

    def __post_init__(self) -> None:
        a = torch.as_tensor(self.axis_dir, dtype=torch.float64).reshape(3)
        if float(a.norm()) < 1e-12:
            raise ShapeError("Turntable.axis_dir: expected a non-zero vector, found 0")
        axis = TurntableAxis(torch.as_tensor(self.axis_point, dtype=torch.float64).reshape(3), a)
        self.axis_point, self.axis_dir = axis.point, axis.dir
        self.angles = [float(x) for x in self.angles]

    @property
    def axis(self) -> TurntableAxis:
        """The rotation axis (float64, world metres)."""
        return TurntableAxis._from_unit(self.axis_point, self.axis_dir)

    def transform(self, angle: float, like: torch.Tensor | None = None) -> torch.Tensor:
        """``T_world_obj`` (4, 4) of the object at ``angle`` (dtype/device of ``like``)."""
        like = self.axis_point if like is None else like
        return self.axis.to(dtype=like.dtype, device=like.device).T_world_obj(float(angle))


@dataclass
class Rig:
    """Cameras (V, one image size), a monitor and its positions, an optional turntable.

    ``monitor_positions[p]`` is ``T_world_monitor`` (4, 4) of position p; position 0 is
    ``monitor.T_world_monitor``.
    """

    cameras: PinholeCamera
    monitor: Monitor
    monitor_positions: list[torch.Tensor] = field(default_factory=list)
    turntable: Turntable | None = None
    camera_names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.monitor_positions:
            self.monitor_positions = [self.monitor.T_world_monitor.clone()]
        self.monitor_positions = [
            torch.as_tensor(T, dtype=torch.float64) for T in self.monitor_positions
        ]
        if not self.camera_names:
            self.camera_names = [f"cam{i}" for i in range(len(self.cameras))]

    def monitor_at(self, position: int) -> Monitor:
        """The monitor at position ``position``."""
        if not 0 <= position < len(self.monitor_positions):
            raise ShapeError(
                f"monitor_position: expected 0..{len(self.monitor_positions) - 1}, found {position}"
            )
        return self.monitor.moved(self.monitor_positions[position])


# ============================================================================ scene
@dataclass
class TransparentObject:
    """A refractive object: ``shape``, ``ior`` (3,) per channel, ``absorption`` (3,) 1/m."""

    shape: S.Shape
    ior: torch.Tensor
    absorption: torch.Tensor
    name: str = ""

    def __post_init__(self) -> None:
        self.ior = torch.as_tensor(self.ior, dtype=torch.float64).reshape(-1).expand(3).clone()
        self.absorption = (
            torch.as_tensor(self.absorption, dtype=torch.float64).reshape(-1).expand(3).clone()
        )


@dataclass
class OpaqueObject:
    """An opaque shape of constant linear ``color`` (3,); ``on_turntable`` rotates it with the
    transparent objects."""

    shape: S.Shape
    color: torch.Tensor
    on_turntable: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        self.color = torch.as_tensor(self.color, dtype=torch.float64).reshape(-1).expand(3).clone()


@dataclass
class Scene:
    """A virtual-lab scene (see docs/virtual_lab.md).

    Attributes:
        name: scene name.
        rig: the :class:`Rig`.
        objects: transparent objects (must not overlap).
        opaque: opaque objects (a table plane, boxes, ...).
        ambient: (3,) the F term added to every pixel (linear).
        noise_sigma: camera noise std, fraction of white (used by callers of ``render``).
        supersample: samples per pixel side; S = supersample ** 2 stratified sub-pixel rays.
        tir: "drop" (a totally internally reflected ray ends, black) or "follow" (it is
            mirrored and traced on, up to ``max_bounces`` interfaces).
        max_bounces: the most interfaces a ray may meet; rays that need more are lost (black).
        environment: (3,) radiance of rays that escape the scene (black by default).
    """

    name: str
    rig: Rig
    objects: list[TransparentObject]
    opaque: list[OpaqueObject] = field(default_factory=list)
    ambient: torch.Tensor = field(default_factory=lambda: torch.zeros(3, dtype=torch.float64))
    noise_sigma: float = 0.0
    supersample: int = 1
    tir: str = "drop"
    max_bounces: int = 8
    environment: torch.Tensor = field(default_factory=lambda: torch.zeros(3, dtype=torch.float64))

    def __post_init__(self) -> None:
        self.ambient = torch.as_tensor(self.ambient, dtype=torch.float64).reshape(-1).expand(3)
        self.environment = (
            torch.as_tensor(self.environment, dtype=torch.float64).reshape(-1).expand(3)
        )
        if self.tir not in ("drop", "follow"):
            raise ShapeError(f"Scene.tir: expected 'drop' or 'follow', found {self.tir!r}")
        if int(self.supersample) < 1:
            raise ShapeError(f"Scene.supersample: expected >= 1, found {self.supersample}")
        self.supersample = int(self.supersample)

    def _view(
        self,
        camera: int,
        monitor_position: int,
        turntable_angle: float,
        dtype: torch.dtype,
        device: torch.device | str | None,
    ) -> tuple[torch.device, PinholeCamera, _Media, dict]:
        """What tracing one view needs: the device, the camera (checked index), the media and
        the tracer's keyword arguments (objects, monitor position, turntable pose)."""
        dev = torch.device(device) if device is not None else torch.device("cpu")
        cams = self.rig.cameras
        if not 0 <= camera < len(cams):
            raise ShapeError(f"camera: expected 0..{len(cams) - 1}, found {camera}")
        cam = cams[camera].to(device=dev, dtype=dtype)
        T_tt = self._turntable_transform(turntable_angle, torch.zeros((), dtype=dtype, device=dev))
        kw = dict(
            objects=self.objects,
            opaque=self.opaque,
            monitor=self.rig.monitor_at(monitor_position),
            tir=self.tir,
            max_bounces=self.max_bounces,
            T_turntable=T_tt,
        )
        return dev, cam, self._media(dtype, dev), kw

    def trace(
        self,
        camera: int = 0,
        monitor_position: int = 0,
        turntable_angle: float = 0.0,
        chunk: int = 65536,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> TraceResult:
        """Trace one view.

        Args:
            camera: index of the rig camera.
            monitor_position: index into ``rig.monitor_positions``.
            turntable_angle: rotation of the objects about the turntable axis (radians; needs
                no turntable when 0).
            chunk: rays traced at once (bounds memory).
            dtype, device: of the computation and of the result.

        Returns:
            A :class:`TraceResult` (H x W pixels of the camera, C = 3, S = supersample ** 2).
        """
        dev, cam, media, kw = self._view(camera, monitor_position, turntable_angle, dtype, device)
        rays = _CameraRays(cam, self.supersample, dtype, dev)
        samples = _trace_samples(rays, media, chunk, kw)
        if rays.S > 1:  # centre rays (channel 0) for the geometric ground truth
            samples.parts += _trace_centres(rays, media, chunk, kw)
        return self._result(samples, rays, kw["monitor"])

    def trace_footprints(
        self,
        camera: int = 0,
        monitor_position: int = 0,
        turntable_angle: float = 0.0,
        *,
        supersample: int | None = None,
        max_supersample: int = 16,
        gap: float = 1.0,
        refine: int = 2,
        chunk: int = 65536,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> FootprintTrace:
        """Trace one view with adaptive supersampling into dense pixel footprints.

        Every pixel is first traced with ``supersample ** 2`` stratified rays (default the
        scene's ``supersample``, at least 2). A pixel is refined -- traced again with
        ``refine`` times as many rays per side -- while two of its neighbouring samples (next to
        each other in the stratified grid, in either direction) land more than ``gap`` monitor
        pixels apart (max norm), or one of them lands on the monitor and the other does not, and
        its side is below ``max_supersample``. With ``gap = 1`` a refined pixel's samples then hit
        every monitor line its footprint crosses, so the light of a pixel that sees tens of lines
        is integrated over all of them instead of a few scattered ones.

        Args:
            camera, monitor_position, turntable_angle: the view (as :meth:`trace`).
            supersample: samples per pixel side of the first pass (>= 2; default the scene's).
            max_supersample: the most samples per pixel side (a pixel still above ``gap`` there
                keeps that level).
            gap: the refinement criterion (monitor pixels between neighbouring samples).
            refine: factor per refinement step on the samples per side (>= 2).
            chunk: rays traced at once (bounded memory); dtype, device: of the computation.

        Returns:
            A :class:`~torchrecon.sim.tracer.FootprintTrace` (``samples`` records each pixel's
            final level).
        """
        base = max(2, int(supersample if supersample is not None else self.supersample))
        if int(max_supersample) < base:
            raise ShapeError(
                f"max_supersample: expected >= the first pass's {base}, found {max_supersample}"
            )
        if int(refine) < 2:
            raise ShapeError(f"refine: expected >= 2, found {refine}")
        if not gap > 0:
            raise ShapeError(f"gap: expected > 0 monitor pixels, found {gap}")
        dev, cam, media, kw = self._view(camera, monitor_position, turntable_angle, dtype, device)
        return _trace_footprints(
            cam, kw["monitor"], media, kw, self.ambient.to(dtype).to(dev), base,
            int(max_supersample), float(gap), int(refine), int(chunk),
        )  # fmt: skip

    def _turntable_transform(self, angle: float, like: torch.Tensor) -> torch.Tensor | None:
        """``T_world_obj`` (4, 4) of the objects at ``angle``, None at 0."""
        if angle == 0.0:
            return None
        if self.rig.turntable is None:
            raise ShapeError(
                f"turntable_angle: the scene {self.name!r} has no turntable, found angle {angle}"
            )
        return self.rig.turntable.transform(angle, like)

    def _media(self, dtype: torch.dtype, dev: torch.device) -> _Media:
        K = len(self.objects)
        if K:
            ior = torch.stack([ob.ior for ob in self.objects]).to(dtype).to(dev)  # (K, 3)
            absorb = torch.stack([ob.absorption for ob in self.objects]).to(dtype).to(dev)
        else:
            ior = torch.ones(0, 3, dtype=dtype, device=dev)
            absorb = torch.zeros(0, 3, dtype=dtype, device=dev)
        env = self.environment.to(dtype).to(dev)
        return _Media(ior, absorb, env, _channel_groups(ior, K, 3))

    def _result(self, r: _Samples, rays: _CameraRays, monitor: Monitor) -> TraceResult:
        """Reshape the per-ray records of :func:`_trace_samples` into a :class:`TraceResult`."""
        H, W, Sn, C, cam = rays.H, rays.W, rays.S, 3, rays.cam
        dtype, dev = rays.dtype, rays.device

        def cat(name):
            return torch.cat([getattr(p, name) for p in r.parts], 0)

        hit = cat("first_hit_object")
        fp = cat("front_point")
        z_cam = transform_points(cam.T_cam_world[0], fp)[:, 2]
        depth = torch.where(hit, z_cam, torch.zeros_like(z_cam))
        on_all = r.on.reshape(H, W, Sn, C).permute(0, 1, 3, 2)
        return TraceResult(
            monitor_rc=r.rc.reshape(H, W, Sn, C, 2).permute(0, 1, 3, 2, 4).contiguous(),
            on_monitor=on_all.contiguous(),
            weight=(r.w.reshape(H, W, Sn, C).permute(0, 1, 3, 2) / Sn).contiguous(),
            background=r.bg.reshape(H, W, Sn, C).mean(2),
            object_mask=r.first_obj.reshape(H, W, Sn).to(dtype).mean(-1),
            hit=hit.reshape(H, W),
            depth=depth.reshape(H, W),
            front_point=fp.reshape(H, W, 3),
            front_normal=cat("front_normal").reshape(H, W, 3),
            back_point=cat("back_point").reshape(H, W, 3),
            back_normal=cat("back_normal").reshape(H, W, 3),
            monitor_dir=cat("final_dir").reshape(H, W, 3),
            n_interfaces=cat("n_interfaces").reshape(H, W),
            tir=cat("tir").reshape(H, W),
            ambient=self.ambient.to(dtype).to(dev),
            monitor=monitor,
            camera=cam,
        )


class _CameraRays:
    """The camera's sample rays in (H, W, S) order, generated per chunk so that memory stays
    bounded by the chunk size."""

    def __init__(
        self, cam: PinholeCamera, supersample: int, dtype: torch.dtype, device: torch.device
    ) -> None:
        self.cam = cam
        self.dtype, self.device = dtype, device
        self.H, self.W = cam.height, cam.width
        self.offsets = stratified_offsets(supersample, dtype=self.dtype, device=self.device)
        self.S = self.offsets.shape[0]
        self.N = self.H * self.W * self.S

    def __call__(self, sl: slice, offs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Origins and directions ``(n, 3)`` of rays ``sl`` with per-pixel offsets ``offs``."""
        n = torch.arange(sl.start, sl.stop, device=self.device)
        s_per = offs.shape[0]
        pix, sample = n // s_per, n % s_per
        W, dtype = self.W, self.dtype
        uv = torch.stack([(pix % W).to(dtype), (pix // W).to(dtype)], -1) + offs[sample]
        o_, d_ = self.cam.rays(uv[None])
        return o_[0], d_[0]


@dataclass
class _Media:
    """Per-object optics of a trace and the channel groups that share every IOR."""

    ior: torch.Tensor  # (K, 3)
    absorb: torch.Tensor  # (K, 3)
    env: torch.Tensor  # (3,)
    groups: list[list[int]]


@dataclass
class _Samples:
    """Per-sample records of every ray (N = H W S, channels C) and the per-ray results kept
    for the geometric ground truth."""

    rc: torch.Tensor  # (N, C, 2)
    on: torch.Tensor  # (N, C)
    w: torch.Tensor  # (N, C)
    bg: torch.Tensor  # (N, C)
    first_obj: torch.Tensor  # (N,)
    parts: list


def _channel_groups(ior: torch.Tensor, K: int, C: int) -> list[list[int]]:
    """Channels that share all IORs are traced together."""
    groups: list[list[int]] = []
    for c in range(C):
        for g in groups:
            if K == 0 or bool(torch.equal(ior[:, g[0]], ior[:, c])):
                g.append(c)
                break
        else:
            groups.append([c])
    return groups


def _trace_samples(rays: _CameraRays, media: _Media, chunk: int, kw: dict) -> _Samples:
    """Trace every sample ray once per channel group, in chunks."""
    N, C, dtype, dev = rays.N, 3, rays.dtype, rays.device
    out = _Samples(
        rc=torch.zeros(N, C, 2, dtype=dtype, device=dev),
        on=torch.zeros(N, C, dtype=torch.bool, device=dev),
        w=torch.zeros(N, C, dtype=dtype, device=dev),
        bg=torch.zeros(N, C, dtype=dtype, device=dev),
        first_obj=torch.zeros(N, dtype=torch.bool, device=dev),
        parts=[],
    )
    # with one sample per pixel the samples are the centre rays: record them directly
    reuse = rays.S == 1
    for g in media.groups:
        gi = torch.tensor(g, device=dev)
        record = reuse and 0 in g
        for s0 in range(0, N, chunk):
            sl = slice(s0, min(N, s0 + chunk))
            o_sl, d_sl = rays(sl, rays.offsets)
            r = trace_rays(
                o_sl,
                d_sl,
                ior=media.ior[:, g[0]],
                absorption=media.absorb[:, gi],
                environment=media.env[gi],
                record=record,
                **kw,
            )
            out.rc[sl, g] = r.monitor_rc[:, None, :].expand(-1, len(g), 2)
            out.on[sl, g] = r.on_monitor[:, None].expand(-1, len(g))
            out.w[sl, g] = r.weight
            out.bg[sl, g] = r.background
            if 0 in g:
                out.first_obj[sl] = r.first_hit_object
            if record:
                out.parts.append(r)
    return out


def _trace_centres(rays: _CameraRays, media: _Media, chunk: int, kw: dict) -> list:
    """The pixel-centre rays of channel 0, traced with their surfaces recorded."""
    centre = torch.zeros(1, 2, dtype=rays.dtype, device=rays.device)
    parts = []
    for s0 in range(0, rays.H * rays.W, chunk):
        sl = slice(s0, min(rays.H * rays.W, s0 + chunk))
        oc, dc = rays(sl, centre)
        parts.append(
            trace_rays(
                oc,
                dc,
                ior=media.ior[:, 0],
                absorption=media.absorb[:, :1],
                environment=media.env[:1],
                **kw,
            )
        )
    return parts


def _sample_level(
    cam: PinholeCamera, pix: torch.Tensor, n: int, media: _Media, kw: dict, chunk: int
) -> dict:
    """Trace pixels ``pix`` with ``n x n`` stratified rays, every channel group.

    Returns per-sample tensors of the ``p = len(pix)`` pixels, ``S = n * n``: a dict with
    ``rc (p, S, C, 2)``, ``on (p, S, C)``, ``w (p, S, C)``, ``bg (p, S, C)``, ``first (p, S)``."""
    dtype, dev = cam.K.dtype, pix.device
    offs = stratified_offsets(n, dtype=dtype, device=dev)
    S, C, P = offs.shape[0], 3, pix.numel()
    W = cam.width
    rc = torch.zeros(P * S, C, 2, dtype=dtype, device=dev)
    on = torch.zeros(P * S, C, dtype=torch.bool, device=dev)
    w = torch.zeros(P * S, C, dtype=dtype, device=dev)
    bg = torch.zeros(P * S, C, dtype=dtype, device=dev)
    first = torch.zeros(P * S, dtype=torch.bool, device=dev)
    for g in media.groups:
        gi = torch.tensor(g, device=dev)
        for s0 in range(0, P * S, chunk):
            s1 = min(P * S, s0 + chunk)
            k = torch.arange(s0, s1, device=dev)
            p = pix[k // S]
            uv = torch.stack([(p % W).to(dtype), (p // W).to(dtype)], -1) + offs[k % S]
            o_, d_ = cam.rays(uv[None])
            r = trace_rays(
                o_[0],
                d_[0],
                ior=media.ior[:, g[0]],
                absorption=media.absorb[:, gi],
                environment=media.env[gi],
                record=False,
                **kw,
            )
            rc[s0:s1, g] = r.monitor_rc[:, None, :].expand(-1, len(g), 2)
            on[s0:s1, g] = r.on_monitor[:, None].expand(-1, len(g))
            w[s0:s1, g] = r.weight
            bg[s0:s1, g] = r.background
            if 0 in g:
                first[s0:s1] = r.first_hit_object
    return {
        "rc": rc.reshape(P, S, C, 2),
        "on": on.reshape(P, S, C),
        "w": w.reshape(P, S, C),
        "bg": bg.reshape(P, S, C),
        "first": first.reshape(P, S),
    }


def _needs_refinement(rc: torch.Tensor, on: torch.Tensor, n: int, gap: float) -> torch.Tensor:
    """``(p,)`` bool: neighbouring samples of the ``n x n`` grid land more than ``gap`` monitor
    pixels apart (both on the monitor), or one lands on it and the other does not.

    ``rc (p, S, C, 2)``, ``on (p, S, C)`` with ``S = n * n`` in row-major (y, x) order."""
    p, S, C = on.shape
    g = rc.reshape(p, n, n, C, 2)
    o = on.reshape(p, n, n, C)
    out = torch.zeros(p, dtype=torch.bool, device=rc.device)
    for dim in (1, 2):
        a = g.narrow(dim, 0, n - 1)
        b = g.narrow(dim, 1, n - 1)
        oa, ob = o.narrow(dim, 0, n - 1), o.narrow(dim, 1, n - 1)
        far = ((a - b).abs().amax(-1) > gap) & oa & ob
        out |= (far | (oa != ob)).flatten(1).any(-1)
    return out


def _merge_entries(pix: torch.Tensor, lv: dict, C: int, monitor: Monitor) -> tuple:
    """Per pixel-channel sums over landing monitor pixels of the samples of ``pix``:
    ``key (n,)`` (pixel-channel * M + monitor pixel, sorted), ``weight (n,)``, ``rc (n, 2)``."""
    P, S = lv["first"].shape
    M = monitor.n_rows * monitor.n_cols
    rc = lv["rc"]
    lp = torch.round(rc).long()
    lr = lp[..., 0].clamp(0, monitor.n_rows - 1)
    lc = lp[..., 1].clamp(0, monitor.n_cols - 1)
    pc = pix[:, None, None] * C + torch.arange(C, device=pix.device)[None, None, :]
    key = (pc * M + lr * monitor.n_cols + lc).expand(P, S, C)
    on = lv["on"] & (lv["w"] > 0)
    k = key[on]
    w = lv["w"][on] / S
    uk, inv = torch.unique(k, return_inverse=True)
    ws = torch.zeros(uk.numel(), dtype=w.dtype, device=w.device).index_add_(0, inv, w)
    rs = torch.zeros(uk.numel(), 2, dtype=w.dtype, device=w.device)
    rs.index_add_(0, inv, w[:, None] * rc[on])
    rs = rs / ws.clamp_min(1e-30)[:, None]
    return uk, ws, rs


def _trace_footprints(
    cam: PinholeCamera, monitor: Monitor, media: _Media, kw: dict, ambient: torch.Tensor,
    base: int, max_ss: int, gap: float, refine: int, chunk: int,
) -> FootprintTrace:  # fmt: skip
    """The adaptive sampler of :meth:`Scene.trace_footprints`."""
    dev, dtype = ambient.device, ambient.dtype
    H, W, C = cam.height, cam.width, 3
    P = H * W
    M = monitor.n_rows * monitor.n_cols
    bg = torch.zeros(P, C, dtype=dtype, device=dev)
    obj = torch.zeros(P, dtype=dtype, device=dev)
    samples = torch.zeros(P, dtype=torch.long, device=dev)
    keys, weights, rcs = [], [], []
    pix = torch.arange(P, device=dev)
    n = base
    while pix.numel():
        lv = _sample_level(cam, pix, n, media, kw, max(1, chunk))
        more = (
            _needs_refinement(lv["rc"], lv["on"], n, gap)
            if n * refine <= max_ss
            else torch.zeros(pix.numel(), dtype=torch.bool, device=dev)
        )
        done = ~more
        if bool(done.any()):
            lvd = {k: v[done] for k, v in lv.items()}
            pd = pix[done]
            S = n * n
            bg[pd] = lvd["bg"].sum(1) / S
            obj[pd] = lvd["first"].to(dtype).mean(1)
            samples[pd] = S
            k, w_, r_ = _merge_entries(pd, lvd, C, monitor)
            keys.append(k)
            weights.append(w_)
            rcs.append(r_)
        pix = pix[more]
        n *= refine
        del lv
    key = torch.cat(keys) if keys else torch.zeros(0, dtype=torch.long, device=dev)
    weight = torch.cat(weights) if weights else torch.zeros(0, dtype=dtype, device=dev)
    rc = torch.cat(rcs) if rcs else torch.zeros(0, 2, dtype=dtype, device=dev)
    order = torch.argsort(key)
    key, weight, rc = key[order], weight[order], rc[order]
    pc = key // M
    offsets = torch.searchsorted(pc, torch.arange(P * C, device=dev))
    return FootprintTrace(
        offsets=offsets,
        pixel=key % M,
        weight=weight,
        rc=rc,
        background=bg.reshape(H, W, C),
        object_mask=obj.reshape(H, W),
        samples=samples.reshape(H, W),
        ambient=ambient,
        monitor=monitor,
        camera=cam,
    )


# ============================================================================ YAML
class _Reader:
    """Reads typed fields from a YAML mapping and names the file and field on errors.

    Scalars are converted by the settings layer (:func:`torchrecon.config.convert`); a field
    that came from a command-line override (``overrides``: dotted paths) is blamed on the
    override, not on the file.
    """

    _TYPES = {"float": float, "int": int, "str": str, "bool": bool, "list": list, "map": dict}

    def __init__(
        self, path: str, overrides: tuple[str, ...] | list[str] = (), override_prefix: str = ""
    ) -> None:
        self.path = path
        self.overrides = tuple(overrides)
        self.override_prefix = override_prefix  # how the user spelled the overrides' root

    def _overridden(self, where: str) -> bool:
        return any(where == p or where.startswith((p + ".", p + "[")) for p in self.overrides)

    def fail(self, where: str, msg: str) -> FormatError:
        if self._overridden(where):
            return FormatError(f"--set {self.override_prefix}{where}: {msg}")
        return FormatError(f"{self.path}: field '{where}': {msg}")

    def mapping(self, d, where: str) -> dict:
        if not isinstance(d, dict):
            raise self.fail(where, f"expected a mapping, found {type(d).__name__}")
        return d

    def get(self, d: dict, key: str, where: str, kind: str, default=...):
        full = f"{where}.{key}" if where else key
        if key not in d or d[key] is None:
            if default is ...:
                raise self.fail(full, "missing (required)")
            return default
        v = d[key]
        if kind in self._TYPES:
            tp = self._TYPES[kind]
            try:
                return convert(v, tp, self.path, full)
            except FormatError:
                raise self.fail(full, f"expected {describe_type(tp)}, found {v!r}") from None
        try:
            if kind.startswith("vec"):
                n = int(kind[3:])
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    v = [v] * n
                t = torch.tensor(v, dtype=torch.float64)
                if t.shape != (n,) or not bool(torch.isfinite(t).all()):
                    raise TypeError
                return t
            if kind in ("mat4", "mat3"):
                n = int(kind[3:])
                t = torch.tensor(v, dtype=torch.float64)
                if t.shape != (n, n):
                    raise TypeError
                return t
        except (TypeError, ValueError):
            pass
        else:
            raise AssertionError(kind)
        expected = {
            "mat4": "a 4x4 matrix (list of 4 rows)",
            "mat3": "a 3x3 matrix (list of 3 rows)",
        }.get(kind, f"a list of {kind[3:]} numbers")
        raise self.fail(full, f"expected {expected}, found {v!r}")

    def check_keys(self, d: dict, allowed: set[str], where: str) -> None:
        extra = sorted(set(d) - allowed)
        if extra:
            raise self.fail(
                f"{where}.{extra[0]}" if where else extra[0],
                f"unknown field (expected one of: {', '.join(sorted(allowed))})",
            )


def _pose_from(r: _Reader, d: dict, where: str, center_key: str = "center") -> torch.Tensor | None:
    if "T_world_monitor" in d:
        return r.get(d, "T_world_monitor", where, "mat4")
    center = r.get(d, center_key, where, "vec3")
    normal = r.get(d, "normal", where, "vec3")
    up = r.get(d, "up", where, "vec3", torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    if float(normal.norm()) < 1e-12:
        raise r.fail(f"{where}.normal", "expected a non-zero vector")
    z = normal / normal.norm()
    y = -(up - (up @ z) * z)  # rows run down the screen: +y is world 'down'
    if float(y.norm()) < 1e-9:
        raise r.fail(f"{where}.up", "expected a vector not parallel to the normal")
    y = y / y.norm()
    x = torch.linalg.cross(y, z)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, center
    return T


_CAM_KEYS = {"name", "width", "height", "fov_x", "K", "eye", "target", "up", "T_world_cam"}


def _parse_camera(r: _Reader, d: dict, where: str) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    r.check_keys(d, _CAM_KEYS, where)
    width = r.get(d, "width", where, "int")
    height = r.get(d, "height", where, "int")
    if width < 1 or height < 1:
        raise r.fail(f"{where}.width", f"expected a positive image size, found {width}x{height}")
    if "T_world_cam" in d:
        T = r.get(d, "T_world_cam", where, "mat4")
    else:
        eye = r.get(d, "eye", where, "vec3")
        target = r.get(d, "target", where, "vec3")
        up = r.get(d, "up", where, "vec3", torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        try:
            T = look_at(eye, target, up)
        except ShapeError as exc:
            raise r.fail(f"{where}.up", str(exc)) from exc
    if "K" in d:
        K = r.get(d, "K", where, "mat3")
    else:
        fov = r.get(d, "fov_x", where, "float")
        if not 0 < fov < math.pi:
            raise r.fail(f"{where}.fov_x", f"expected radians in (0, pi), found {fov}")
        K = PinholeCamera.from_fov(width, height, fov, T).K[0]
    return K, T, width, height


def _parse_rig(r: _Reader, d: dict, where: str) -> Rig:
    r.mapping(d, where or "rig")
    r.check_keys(d, {"camera", "cameras", "monitor", "monitor_positions", "turntable"}, where)
    defaults = r.get(d, "camera", where, "map", {})
    r.check_keys(defaults, _CAM_KEYS, f"{where}.camera" if where else "camera")
    cams = r.get(d, "cameras", where, "list", None)
    if cams is None:
        cams = [{}]
    if not cams:
        raise r.fail(f"{where}.cameras" if where else "cameras", "expected at least one camera")
    Ks, Ts, names, size = [], [], [], None
    for i, c in enumerate(cams):
        cw = f"{where}.cameras[{i}]" if where else f"cameras[{i}]"
        r.mapping(c, cw)
        merged = deep_merge(defaults, c)
        K, T, w, h = _parse_camera(r, merged, cw)
        if size is not None and size != (w, h):
            raise r.fail(
                f"{cw}.width", f"expected every camera at {size[0]}x{size[1]}, found {w}x{h}"
            )
        size = (w, h)
        Ks.append(K)
        Ts.append(T)
        names.append(str(merged.get("name", f"cam{i}")))
    cameras = PinholeCamera(torch.stack(Ks), torch.stack(Ts), size[0], size[1])

    mw = f"{where}.monitor" if where else "monitor"
    md = r.mapping(r.get(d, "monitor", where, "map"), mw)
    r.check_keys(
        md,
        {
            "n_rows",
            "n_cols",
            "width_m",
            "height_m",
            "center",
            "normal",
            "up",
            "T_world_monitor",
            "gamma",
            "brightness",
        },
        mw,
    )
    n_rows, n_cols = r.get(md, "n_rows", mw, "int"), r.get(md, "n_cols", mw, "int")
    width_m, height_m = r.get(md, "width_m", mw, "float"), r.get(md, "height_m", mw, "float")
    for k, v in (
        ("n_rows", n_rows),
        ("n_cols", n_cols),
        ("width_m", width_m),
        ("height_m", height_m),
    ):
        if not v > 0:
            raise r.fail(f"{mw}.{k}", f"expected > 0, found {v}")
    gamma = r.get(md, "gamma", mw, "float", 2.2)
    if not gamma > 0:
        raise r.fail(f"{mw}.gamma", f"expected > 0, found {gamma}")
    monitor = Monitor(
        n_rows,
        n_cols,
        width_m,
        height_m,
        _pose_from(r, md, mw),
        gamma,
        r.get(md, "brightness", mw, "float", 1.0),
    )
    positions = []
    pw = f"{where}.monitor_positions" if where else "monitor_positions"
    for i, p in enumerate(r.get(d, "monitor_positions", where, "list", [0.0])):
        if isinstance(p, (int, float)) and not isinstance(p, bool):
            T = monitor.T_world_monitor.clone()
            T[:3, 3] = T[:3, 3] + float(p) * T[:3, 2]
        elif isinstance(p, dict):
            T = _pose_from(r, p, f"{pw}[{i}]")
        else:
            raise r.fail(
                f"{pw}[{i}]",
                f"expected an offset (m) along the monitor normal or a pose, found {p!r}",
            )
        positions.append(T)
    if not positions:
        raise r.fail(pw, "expected at least one monitor position")
    monitor = monitor.moved(positions[0])
    turntable = None
    td = r.get(d, "turntable", where, "map", None)
    if td is not None:
        tw = f"{where}.turntable" if where else "turntable"
        r.check_keys(td, {"axis_point", "axis_dir", "angles", "n_angles"}, tw)
        if "angles" in td:
            angles = [float(a) for a in r.get(td, "angles", tw, "list")]
        else:
            n = r.get(td, "n_angles", tw, "int")
            if n < 1:
                raise r.fail(f"{tw}.n_angles", f"expected >= 1, found {n}")
            angles = [2 * math.pi * i / n for i in range(n)]
        axis_dir = r.get(td, "axis_dir", tw, "vec3", torch.tensor([0.0, 0.0, 1.0]))
        if float(axis_dir.norm()) < 1e-12:
            raise r.fail(f"{tw}.axis_dir", "expected a non-zero vector")
        turntable = Turntable(r.get(td, "axis_point", tw, "vec3"), axis_dir, angles)
    return Rig(cameras, monitor, positions, turntable, names)


def _parse_shape(r: _Reader, d: dict, where: str, base_dir: Path) -> S.Shape:
    r.mapping(d, where)
    kind = r.get(d, "type", where, "str")
    vec0 = torch.zeros(3, dtype=torch.float64)

    def rot(key="rotation"):
        if key not in d:
            return None
        v = d[key]
        if isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v):
            from torchrecon.geometry.transforms import axis_angle_to_matrix

            return axis_angle_to_matrix(torch.tensor(v, dtype=torch.float64))
        return r.get(d, key, where, "mat3")

    try:
        if kind == "sphere":
            r.check_keys(d, {"type", "center", "radius"}, where)
            radius = r.get(d, "radius", where, "float")
            if not radius > 0:
                raise r.fail(f"{where}.radius", f"expected > 0, found {radius}")
            return S.Sphere(r.get(d, "center", where, "vec3"), radius)
        if kind == "ellipsoid":
            r.check_keys(d, {"type", "center", "radii", "rotation"}, where)
            return S.Ellipsoid(
                r.get(d, "center", where, "vec3"), r.get(d, "radii", where, "vec3"), rot()
            )
        if kind == "plane":
            r.check_keys(d, {"type", "point", "normal"}, where)
            return S.Plane(r.get(d, "point", where, "vec3"), r.get(d, "normal", where, "vec3"))
        if kind == "box":
            r.check_keys(d, {"type", "center", "half_size", "rotation"}, where)
            return S.Box(
                r.get(d, "center", where, "vec3"), r.get(d, "half_size", where, "vec3"), rot()
            )
        if kind == "glass":
            r.check_keys(
                d, {"type", "base", "axis", "radius", "inner_radius", "height", "bottom"}, where
            )
            return S.Glass(
                r.get(d, "base", where, "vec3"),
                r.get(d, "axis", where, "vec3", torch.tensor([0.0, 0.0, 1.0])),
                r.get(d, "radius", where, "float"),
                r.get(d, "inner_radius", where, "float"),
                r.get(d, "height", where, "float"),
                r.get(d, "bottom", where, "float"),
            )
        if kind == "mesh":
            r.check_keys(d, {"type", "file", "scale", "translate", "smooth"}, where)
            f = Path(r.get(d, "file", where, "str"))
            if not f.is_absolute():
                f = base_dir / f
            if not f.is_file():
                raise r.fail(f"{where}.file", f"expected a mesh file, found no file {f}")
            return S.TriangleMesh.from_file(
                f,
                scale=r.get(d, "scale", where, "float", 1.0),
                translate=r.get(d, "translate", where, "vec3", vec0).tolist(),
                smooth=r.get(d, "smooth", where, "bool", True),
            )
        if kind == "blob":
            r.check_keys(
                d,
                {
                    "type",
                    "center",
                    "radius",
                    "amplitude",
                    "frequency",
                    "subdivisions",
                    "seed",
                    "n_waves",
                    "rotation",
                },
                where,
            )
            return S.bumpy_blob(
                radius=r.get(d, "radius", where, "float"),
                amplitude=r.get(d, "amplitude", where, "float", 0.2),
                frequency=r.get(d, "frequency", where, "int", 3),
                subdivisions=r.get(d, "subdivisions", where, "int", 4),
                seed=r.get(d, "seed", where, "int", 0),
                center=r.get(d, "center", where, "vec3").tolist(),
                n_waves=r.get(d, "n_waves", where, "int", 6),
                rotation=r.get(d, "rotation", where, "vec3", vec0).tolist(),
            )
        if kind == "torus_knot":
            r.check_keys(
                d, {"type", "center", "p", "q", "radius", "tube", "n_u", "n_v", "rotation"}, where
            )
            return S.torus_knot(
                p=r.get(d, "p", where, "int", 2),
                q=r.get(d, "q", where, "int", 3),
                radius=r.get(d, "radius", where, "float"),
                tube=r.get(d, "tube", where, "float"),
                n_u=r.get(d, "n_u", where, "int", 256),
                n_v=r.get(d, "n_v", where, "int", 20),
                center=r.get(d, "center", where, "vec3").tolist(),
                rotation=r.get(d, "rotation", where, "vec3", vec0).tolist(),
            )
        if kind in _SOLIDS:
            fn, params = _SOLIDS[kind]
            r.check_keys(d, {"type", "center", "rotation", *params}, where)
            kw = {k: r.get(d, k, where, t) for k, t in params.items() if k in d}
            for k in ("center", "rotation"):
                if k in d:
                    kw[k] = r.get(d, k, where, "vec3").tolist()
            if "radii" in kw:
                kw["radii"] = kw["radii"].tolist()
            return fn(**kw)
    except ShapeError as exc:
        raise r.fail(where, str(exc)) from exc
    raise r.fail(
        f"{where}.type",
        "expected one of sphere, ellipsoid, plane, box, glass, mesh, blob, torus_knot, "
        f"{', '.join(_SOLIDS)}; found {kind!r}",
    )


# the procedural solids with concavities (sim/shapes.py): type -> (maker, its fields' kinds)
_SOLIDS = {
    "bowl": (S.bowl, {"radius": "float", "wall": "float", "depth": "float", "pitch": "float",
                      "seed": "int", "wobble": "float"}),
    "saddle": (S.saddle, {"radius": "float", "thickness": "float", "curvature": "float",
                          "pitch": "float", "seed": "int", "wobble": "float"}),
    "ring": (S.ring, {"radius": "float", "tube": "float", "groove": "float", "pitch": "float",
                      "seed": "int", "wobble": "float"}),
    "figurine": (S.figurine, {"height": "float", "pitch": "float", "seed": "int",
                              "wobble": "float"}),
    "superquadric": (S.superquadric, {"radii": "vec3", "exponent": "float", "pitch": "float"}),
    "dish": (S.dish, {"radius": "float", "height": "float", "hollow_radius": "float",
                      "hollow_depth": "float", "rounding": "float", "pitch": "float",
                      "seed": "int", "wobble": "float"}),
}  # fmt: skip


def _resolve_rig(r: _Reader, data: dict, base_dir: Path) -> Rig:
    rd = data.get("rig")
    if rd is None:
        raise r.fail("rig", "missing (required)")
    if isinstance(rd, str):
        rp = Path(rd)
        if not rp.is_absolute():
            rp = base_dir / rp
        rig_data = load_yaml_mapping(rp, "rig file")
        over = data.get("rig_overrides") or {}
        rig_data = deep_merge(rig_data.get("rig", rig_data), r.mapping(over, "rig_overrides"))
        pre = "rig_overrides."
        rig_over = [p[len(pre) :] for p in r.overrides if p.startswith(pre)]
        return _parse_rig(_Reader(str(rp), rig_over, pre), rig_data, "")
    return _parse_rig(r, r.mapping(rd, "rig"), "rig")


def scene_from_dict(
    data: dict,
    source: str = "<dict>",
    base_dir: str | os.PathLike = ".",
    overrides: tuple[str, ...] | list[str] = (),
) -> Scene:
    """Build a :class:`Scene` from an already-parsed YAML mapping (``source`` names it in errors;
    fields at the dotted paths ``overrides`` came from ``--set`` and errors there name it)."""
    r = _Reader(source, overrides)
    base = Path(base_dir)
    r.check_keys(
        data,
        {
            "name",
            "rig",
            "rig_overrides",
            "objects",
            "opaque",
            "ambient",
            "noise_sigma",
            "supersample",
            "tir",
            "max_bounces",
            "environment",
        },
        "",
    )
    rig = _resolve_rig(r, data, base)
    objects = []
    for i, od in enumerate(r.get(data, "objects", "", "list", [])):
        w = f"objects[{i}]"
        r.mapping(od, w)
        r.check_keys(od, {"name", "shape", "ior", "absorption"}, w)
        ior = r.get(od, "ior", w, "vec3", torch.full((3,), 1.5, dtype=torch.float64))
        if not bool((ior >= 1.0).all()):
            raise r.fail(f"{w}.ior", f"expected >= 1 per channel, found {ior.tolist()}")
        ab = r.get(od, "absorption", w, "vec3", torch.zeros(3, dtype=torch.float64))
        if not bool((ab >= 0).all()):
            raise r.fail(f"{w}.absorption", f"expected >= 0 (1/m), found {ab.tolist()}")
        shape = _parse_shape(r, r.get(od, "shape", w, "map"), f"{w}.shape", base)
        objects.append(TransparentObject(shape, ior, ab, str(od.get("name", f"object{i}"))))
    opaque = []
    for i, od in enumerate(r.get(data, "opaque", "", "list", [])):
        w = f"opaque[{i}]"
        r.mapping(od, w)
        r.check_keys(od, {"name", "shape", "color", "on_turntable"}, w)
        col = r.get(od, "color", w, "vec3")
        if not bool((col >= 0).all()):
            raise r.fail(f"{w}.color", f"expected >= 0 (linear), found {col.tolist()}")
        shape = _parse_shape(r, r.get(od, "shape", w, "map"), f"{w}.shape", base)
        opaque.append(
            OpaqueObject(
                shape,
                col,
                r.get(od, "on_turntable", w, "bool", False),
                str(od.get("name", f"opaque{i}")),
            )
        )
    tir = r.get(data, "tir", "", "str", "drop")
    if tir not in ("drop", "follow"):
        raise r.fail("tir", f"expected 'drop' or 'follow', found {tir!r}")
    ss = r.get(data, "supersample", "", "int", 1)
    if ss < 1:
        raise r.fail("supersample", f"expected >= 1, found {ss}")
    mb = r.get(data, "max_bounces", "", "int", 8)
    if mb < 1:
        raise r.fail("max_bounces", f"expected >= 1, found {mb}")
    noise = r.get(data, "noise_sigma", "", "float", 0.0)
    if noise < 0:
        raise r.fail("noise_sigma", f"expected >= 0, found {noise}")
    return Scene(
        name=r.get(data, "name", "", "str", Path(source).stem),
        rig=rig,
        objects=objects,
        opaque=opaque,
        ambient=r.get(data, "ambient", "", "vec3", torch.zeros(3, dtype=torch.float64)),
        noise_sigma=noise,
        supersample=ss,
        tir=tir,
        max_bounces=mb,
        environment=r.get(data, "environment", "", "vec3", torch.zeros(3, dtype=torch.float64)),
    )


def load_scene(path: str | os.PathLike, overrides: dict | None = None) -> Scene:
    """Load a scene YAML (docs/virtual_lab.md).

    Args:
        path: the YAML file.
        overrides: a mapping deep-merged into the file's content before parsing, e.g.
            ``{"rig": {"camera": {"width": 640, "height": 480}, "monitor": {"n_rows": 1024}}}``
            (for a scene whose ``rig`` names a rig file, use ``{"rig_overrides": {...}}``).

    Raises:
        FormatError: naming the file and the field, on any bad input.
    """
    p = Path(path)
    data = load_yaml_mapping(p, "scene file")
    paths: list[str] = []
    if overrides:
        data = deep_merge(data, overrides)
        paths = override_paths(overrides)
    return scene_from_dict(data, str(p), p.parent, paths)


def load_rig(path: str | os.PathLike, overrides: dict | None = None) -> Rig:
    """Load a rig-only YAML (``camera``/``cameras``, ``monitor``, ``monitor_positions``,
    ``turntable``; optionally nested under a top-level ``rig`` key)."""
    p = Path(path)
    data = load_yaml_mapping(p, "rig file")
    data = data.get("rig", data) if isinstance(data.get("rig"), dict) else data
    paths: list[str] = []
    if overrides:
        data = deep_merge(data, overrides)
        paths = override_paths(overrides)
    return _parse_rig(_Reader(str(p), paths), data, "")


__all__ = [
    "Monitor",
    "Turntable",
    "Rig",
    "TransparentObject",
    "OpaqueObject",
    "Scene",
    "load_scene",
    "load_rig",
    "scene_from_dict",
]
