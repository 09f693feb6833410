"""Batched refractive ray tracing with ground truth: the core of the virtual lab.

Camera rays are traced *backwards* (from the camera into the scene); by reversibility they
follow the light's path in reverse. At each interface of a transparent object the ray is
refracted (Snell, per-channel IOR), weighted by the unpolarised Fresnel transmittance, and
inside the object it is attenuated by Beer-Lambert absorption ``exp(-alpha_c L)``. The
reflected part at an interface is dropped (this is a transmission-only tracer), except under
total internal reflection with ``tir="follow"``, where the ray is mirrored (100 % reflected)
and traced on; with ``tir="drop"`` a totally internally reflected ray ends and contributes
nothing. A ray ends on the monitor's active area (the light it records is the monitor's
emission there), on an opaque object (its constant linear colour), on the back of the monitor
(black) or nowhere (the environment colour, black by default).

Inside/outside is decided by the orientation of the outward normal at each hit
(``dot(dir, n) < 0``: entering). Objects must not overlap: leaving an object returns the ray
to air (IOR 1). Hollow and non-convex objects are fine (the ray may enter and leave many
times, up to ``max_bounces`` interfaces).

The result of a trace, :class:`TraceResult`, renders the camera image for any monitor image:
``C = F + background + sum_s weight_s * emitted(B[landing pixel of s])`` (the matting paper's
``C = F + rho * sum W B`` with ``rho * W`` folded into the per-sample weights).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import torch

from torchrecon.errors import ShapeError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.optics import fresnel_transmittance, refract
from torchrecon.image_values import to_unit_float_tensor
from torchrecon.shape_check import check_shape
from torchrecon.tensor_dataclass import TensorDataclass


@dataclass
class RayBatchResult:
    """Per-ray outcome of :func:`trace_rays` (N rays, C channels sharing one IOR set)."""

    monitor_rc: torch.Tensor  # (N, 2)
    on_monitor: torch.Tensor  # (N,)
    weight: torch.Tensor  # (N, C) transport weight (not divided by S)
    background: torch.Tensor  # (N, C) radiance of rays that end elsewhere (times transport)
    first_hit_object: torch.Tensor  # (N,) bool: the first thing hit is a transparent object
    first_t: torch.Tensor  # (N,) distance to the first transparent hit (0 where none)
    front_point: torch.Tensor  # (N, 3)
    front_normal: torch.Tensor  # (N, 3)
    back_point: torch.Tensor  # (N, 3)
    back_normal: torch.Tensor  # (N, 3)
    final_dir: torch.Tensor  # (N, 3)
    n_interfaces: torch.Tensor  # (N,) long
    tir: torch.Tensor  # (N,) bool


@dataclass
class _TurntableFrame:
    """The transparent objects' frame: world turned by ``T_turntable`` (identity when None)."""

    R: torch.Tensor | None  # (3, 3)
    t: torch.Tensor | None  # (3,)

    @classmethod
    def of(cls, T_turntable: torch.Tensor | None, dt: torch.dtype, dev) -> _TurntableFrame:
        if T_turntable is None:
            return cls(None, None)
        Tt = T_turntable.to(dtype=dt, device=dev)
        return cls(Tt[:3, :3], Tt[:3, 3])

    def to_obj(self, o: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.R is None:
            return o, d
        return (o - self.t) @ self.R, d @ self.R  # R^T (o - t), R^T d

    def normal_from_obj(self, n: torch.Tensor) -> torch.Tensor:
        return n if self.R is None else n @ self.R.T


@dataclass
class _Hits:
    """The nearest thing each of the M active rays meets."""

    t: torch.Tensor  # (M,) distance (inf: nothing)
    n: torch.Tensor  # (M, 3) outward normal of a transparent object hit
    kind: torch.Tensor  # (M,) long: 0 none, 1 object, 2 opaque (or the monitor's back), 3 monitor
    obj: torch.Tensor  # (M,) long: index of the object hit
    color: torch.Tensor  # (M, C) colour of an opaque hit
    plane: torch.Tensor  # (M,) bool: the ray meets the monitor plane ahead
    rc: torch.Tensor  # (M, 2) monitor (row, col) where it does


@dataclass
class _Active:
    """The rays still being traced (compacted every iteration); ``ids`` index the outputs."""

    ids: torch.Tensor  # (M,)
    o: torch.Tensor  # (M, 3)
    d: torch.Tensor  # (M, 3)
    w: torch.Tensor  # (M, C) transport so far
    medium: torch.Tensor  # (M,) object the ray is inside, -1 in air
    carry: torch.Tensor  # (M,) path already travelled on the current segment (the restart step)
    n_int: torch.Tensor  # (M,) interfaces crossed
    n_ev: torch.Tensor  # (M,) interface events (crossings + TIR bounces)
    tir_any: torch.Tensor  # (M,) bool
    geo: list[torch.Tensor] | None  # front point, front normal, back point, back normal (M, 3)


@dataclass
class _Interface:
    """What the nearest hit does to each active ray."""

    ww: torch.Tensor  # (M, C) transport after absorption along the segment
    p: torch.Tensor  # (M, 3) the hit point (the origin where no object is hit)
    d_new: torch.Tensor  # (M, 3) direction after refraction (or reflection)
    Tf: torch.Tensor  # (M,) Fresnel transmittance
    cross: torch.Tensor  # (M,) bool: the ray crosses an interface
    entering: torch.Tensor  # (M,) bool
    still: torch.Tensor  # (M,) bool: the ray goes on


def _nearest_hits(
    a: _Active, objects: list, opaque: list, colors: list, monitor, frame: _TurntableFrame,
    m_origin: torch.Tensor, m_z: torch.Tensor, C: int,
) -> _Hits:  # fmt: skip
    o, d = a.o, a.d
    M = a.ids.numel()
    dt, dev = o.dtype, o.device
    best_t = torch.full((M,), math.inf, dtype=dt, device=dev)
    best_n = torch.zeros(M, 3, dtype=dt, device=dev)
    best_kind = torch.zeros(M, dtype=torch.long, device=dev)  # 0 none 1 obj 2 opaque 3 mon
    best_id = torch.zeros(M, dtype=torch.long, device=dev)
    best_col = torch.zeros(M, C, dtype=dt, device=dev)
    o_t, d_t = frame.to_obj(o, d)
    for k, obj in enumerate(objects):
        t, n, h = obj.shape.intersect(o_t, d_t)
        better = h & (t < best_t)
        best_t = torch.where(better, t, best_t)
        best_n = torch.where(better[:, None], frame.normal_from_obj(n), best_n)
        best_kind = best_kind.masked_fill(better, 1)
        best_id = best_id.masked_fill(better, k)
    for op, col in zip(opaque, colors):
        t, _, h = op.shape.intersect(o_t, d_t) if op.on_turntable else op.shape.intersect(o, d)
        better = h & (t < best_t)
        best_t = torch.where(better, t, best_t)
        best_kind = best_kind.masked_fill(better, 2)
        best_col = torch.where(better[:, None], col, best_col)
    # the monitor plane
    den = d @ m_z
    ok = den.abs() > 1e-12
    tm = ((m_origin - o) @ m_z) / torch.where(ok, den, torch.ones_like(den))
    ok = ok & (tm > 1e-9)
    pm = o + torch.where(ok, tm, torch.zeros_like(tm))[:, None] * d
    rc = monitor.world_to_pixel(pm)
    better = ok & monitor.in_active_area(rc) & (tm < best_t)
    best_t = torch.where(better, tm, best_t)
    front = den > 0  # travelling away from the viewer: sees the emitting face
    best_kind = best_kind.masked_fill(better & front, 3).masked_fill(better & ~front, 2)
    best_col = best_col.masked_fill((better & ~front)[:, None], 0.0)
    return _Hits(best_t, best_n, best_kind, best_id, best_col, ok, rc)


def _interface(
    a: _Active, h: _Hits, ior: torch.Tensor, absorption: torch.Tensor, tir: str,
    max_bounces: int, last: bool,
) -> _Interface:  # fmt: skip
    """Absorption along the segment, then refraction / Fresnel / TIR at the hit; updates the
    counters and the recorded surfaces of ``a`` in place."""
    d, dt = a.d, a.d.dtype
    at_obj = h.kind == 1
    hit_any = h.kind > 0
    seg = torch.where(hit_any, h.t, torch.zeros_like(h.t)) + a.carry
    inside = a.medium >= 0
    # Beer-Lambert along the segment for rays inside an object
    alpha = absorption[a.medium.clamp_min(0)] * inside[:, None].to(dt)
    ww = a.w * torch.exp(-alpha * seg[:, None])

    # interfaces
    p = a.o + torch.where(at_obj, h.t, torch.zeros_like(h.t))[:, None] * d
    cosd = (d * h.n).sum(-1)
    entering = cosd < 0
    n_obj = ior[h.obj]
    n_cur = torch.where(inside, ior[a.medium.clamp_min(0)], torch.ones_like(n_obj))
    one = torch.ones_like(n_obj)
    eta = torch.where(entering, n_cur, n_obj) / torch.where(entering, n_obj, one)
    d_new, is_tir = refract(d, h.n, eta)
    Tf = fresnel_transmittance(cosd.abs(), eta)
    is_tir = is_tir & at_obj
    cross = at_obj & ~is_tir
    follow = is_tir & (tir == "follow")
    a.tir_any = a.tir_any | is_tir
    a.n_int = a.n_int + cross.long()
    a.n_ev = a.n_ev + at_obj.long()
    if a.geo is not None:
        fp, fn, bp, bn = a.geo
        first_cross = (cross & (a.n_int == 1))[:, None]
        fp = torch.where(first_cross, p, fp)
        fn = torch.where(first_cross, h.n, fn)
        exit_cross = (cross & ~entering)[:, None]
        bp = torch.where(exit_cross, p, bp)
        bn = torch.where(exit_cross, h.n, bn)
        a.geo = [fp, fn, bp, bn]
    still = (cross | follow) & (a.n_ev <= max_bounces)
    if last:
        still = torch.zeros_like(still)  # out of bounces: lost
    return _Interface(ww, p, d_new, Tf, cross, entering, still)


@dataclass
class _Outputs:
    """The per-ray results (full size N), written once per ray when it leaves the active set."""

    rc: torch.Tensor
    on_mon: torch.Tensor
    w: torch.Tensor
    bg: torch.Tensor
    first_obj: torch.Tensor
    first_t: torch.Tensor
    dir: torch.Tensor
    nint: torch.Tensor
    tir: torch.Tensor
    geo: list[torch.Tensor]  # front point, front normal, back point, back normal

    @classmethod
    def empty(cls, dirs: torch.Tensor, C: int) -> _Outputs:
        N, dt, dev = dirs.shape[0], dirs.dtype, dirs.device
        z3 = torch.zeros(N, 3, dtype=dt, device=dev)
        return cls(
            rc=torch.zeros(N, 2, dtype=dt, device=dev),
            on_mon=torch.zeros(N, dtype=torch.bool, device=dev),
            w=torch.zeros(N, C, dtype=dt, device=dev),
            bg=torch.zeros(N, C, dtype=dt, device=dev),
            first_obj=torch.zeros(N, dtype=torch.bool, device=dev),
            first_t=torch.zeros(N, dtype=dt, device=dev),
            dir=dirs.clone(),
            nint=torch.zeros(N, dtype=torch.long, device=dev),
            tir=torch.zeros(N, dtype=torch.bool, device=dev),
            geo=[z3, z3.clone(), z3.clone(), z3.clone()],
        )

    def retire(self, a: _Active, h: _Hits, s: _Interface, environment: torch.Tensor) -> None:
        """Write the rays of ``a`` that stop now (``~s.still``)."""
        dt = a.d.dtype
        leave = ~s.still
        li = a.ids[leave]
        at_obj = h.kind == 1
        end_mon = (h.kind == 3)[leave]
        end_opq = (h.kind == 2)[leave]
        inside = a.medium >= 0
        escaped = (~(h.kind > 0) & ~inside)[leave]  # inside & no hit: numerically leaked, lost
        self.rc[li] = torch.where((h.plane & ~at_obj)[leave][:, None], h.rc[leave], self.rc[li])
        self.on_mon[li] = end_mon
        wl = s.ww[leave]
        self.w[li] = wl * end_mon[:, None].to(dt)
        self.bg[li] = wl * (
            h.color[leave] * end_opq[:, None].to(dt) + environment * escaped[:, None].to(dt)
        )
        self.dir[li] = a.d[leave]
        self.nint[li] = a.n_int[leave]
        self.tir[li] = a.tir_any[leave]
        if a.geo is not None:
            for out, g in zip(self.geo, a.geo):
                out[li] = g[leave]

    def result(self) -> RayBatchResult:
        fp, fn, bp, bn = self.geo
        return RayBatchResult(
            monitor_rc=self.rc,
            on_monitor=self.on_mon,
            weight=self.w,
            background=self.bg,
            first_hit_object=self.first_obj,
            first_t=self.first_t,
            front_point=fp,
            front_normal=fn,
            back_point=bp,
            back_normal=bn,
            final_dir=self.dir,
            n_interfaces=self.nint,
            tir=self.tir,
        )


def _compact(a: _Active, h: _Hits, s: _Interface, step: float) -> _Active:
    """The rays that go on, restarted ``step`` past the interface along their new direction."""
    still = s.still
    ids = a.ids[still]
    return _Active(
        ids=ids,
        o=(s.p + step * s.d_new)[still],
        d=s.d_new[still],
        w=torch.where(s.cross[:, None], s.ww * s.Tf[:, None], s.ww)[still],
        medium=torch.where(s.cross & s.entering, h.obj, torch.where(s.cross, -1, a.medium))[still],
        carry=torch.full((ids.numel(),), step, dtype=a.o.dtype, device=a.o.device),
        n_int=a.n_int[still],
        n_ev=a.n_ev[still],
        tir_any=a.tir_any[still],
        geo=None if a.geo is None else [g[still] for g in a.geo],
    )


def trace_rays(
    origins: torch.Tensor,
    dirs: torch.Tensor,
    objects: list,
    opaque: list,
    monitor,
    ior: torch.Tensor,
    absorption: torch.Tensor,
    environment: torch.Tensor,
    tir: str = "drop",
    max_bounces: int = 8,
    T_turntable: torch.Tensor | None = None,
    step: float | None = None,
    record: bool = True,
) -> RayBatchResult:
    """Trace ``N`` rays through the scene for one set of IORs.

    Args:
        origins: (N, 3) world ray origins; dirs: (N, 3) unit directions.
        objects: transparent objects (``.shape`` with ``intersect``), K of them.
        opaque: opaque objects (``.shape``, ``.color (3,)``, ``.on_turntable``).
        monitor: the :class:`~torchrecon.sim.scenes.Monitor` (its pose is the one used).
        ior: (K,) refractive index of each object for this channel group.
        absorption: (K, C) Beer-Lambert coefficient (1/m) of each object per channel.
        environment: (C,) radiance of rays that escape.
        tir: ``"drop"`` or ``"follow"``.
        max_bounces: the most interfaces (refractions + TIR reflections) a ray may meet.
        T_turntable: (4, 4) world transform applied to the transparent objects (and opaque
            objects marked ``on_turntable``), or None.
        step: after each interface the ray restarts this far (m) along its new direction, so
            that rounding cannot make it hit the surface it just crossed again (the path stays on
            the same line and its length is accounted for). Default 1e-5 in float32, 1e-9 in
            float64.
        record: also return the front/back points and normals (else they are zeros).

    Returns:
        A :class:`RayBatchResult` of per-ray tensors.
    """
    dims = check_shape(origins, "N 3", "origins")
    check_shape(dirs, "N 3", "dirs", dims=dims)
    if tir not in ("drop", "follow"):
        raise ShapeError(f"tir: expected 'drop' or 'follow', found {tir!r}")
    N = origins.shape[0]
    dev, dt = origins.device, origins.dtype
    C = absorption.shape[1]
    ior = ior.to(dtype=dt, device=dev)
    absorption = absorption.to(dtype=dt, device=dev)
    environment = environment.to(dtype=dt, device=dev)
    if ior.numel() == 0:  # no transparent object: a dummy row keeps the indexing simple
        ior = torch.ones(1, dtype=dt, device=dev)
        absorption = torch.zeros(1, C, dtype=dt, device=dev)
    if step is None:
        step = 1e-9 if dt == torch.float64 else 1e-5
    colors = [op.color.to(dtype=dt, device=dev)[:C] for op in opaque]
    Tm = monitor.T_world_monitor.to(dtype=dt, device=dev)
    m_origin, m_z = Tm[:3, 3], Tm[:3, 2]
    frame = _TurntableFrame.of(T_turntable, dt, dev)

    out = _Outputs.empty(dirs, C)
    z3 = torch.zeros(N, 3, dtype=dt, device=dev)
    a = _Active(
        ids=torch.arange(N, device=dev),
        o=origins,
        d=dirs,
        w=torch.ones(N, C, dtype=dt, device=dev),
        medium=torch.full((N,), -1, dtype=torch.long, device=dev),
        carry=torch.zeros(N, dtype=dt, device=dev),
        n_int=torch.zeros(N, dtype=torch.long, device=dev),
        n_ev=torch.zeros(N, dtype=torch.long, device=dev),
        tir_any=torch.zeros(N, dtype=torch.bool, device=dev),
        geo=[z3.clone(), z3.clone(), z3.clone(), z3.clone()] if record else None,
    )
    for it in range(max_bounces + 1):
        if a.ids.numel() == 0:
            break
        h = _nearest_hits(a, objects, opaque, colors, monitor, frame, m_origin, m_z, C)
        if it == 0:
            at_obj = h.kind == 1
            out.first_obj[a.ids] = at_obj
            out.first_t[a.ids] = torch.where(at_obj, h.t, torch.zeros_like(h.t))
        s = _interface(a, h, ior, absorption, tir, max_bounces, last=it == max_bounces)
        out.retire(a, h, s, environment)
        a = _compact(a, h, s, step)
    return out.result()


@dataclass
class TraceResult(TensorDataclass):
    """Everything the virtual lab knows about one camera view (H x W pixels, C = 3 channels,
    S samples per pixel).

    Attributes:
        monitor_rc: (H, W, C, S, 2) continuous monitor (row, col) where each sample's final ray
            meets the monitor plane (0 where it never does).
        on_monitor: (H, W, C, S) bool, the sample ends on the monitor's active area.
        weight: (H, W, C, S) transport weight = Fresnel transmittance x Beer-Lambert / S, 0
            where not ``on_monitor`` (a pixel that sees the monitor directly has 1/S).
        background: (H, W, C) linear radiance of samples that end elsewhere (opaque things,
            the environment), already divided by S.
        object_mask: (H, W) fraction of samples whose first hit is a transparent object.
        hit: (H, W) bool, the pixel-centre ray (channel 0) hits a transparent object first.
        depth: (H, W) camera z of that first hit, 0 where not hit.
        front_point, front_normal: (H, W, 3) world, first surface the centre ray crosses
            (where the light exits toward the camera) and its outward unit normal (0 if none).
        back_point, back_normal: (H, W, 3) world, the last surface the centre ray crosses
            leaving the object toward the monitor (where the light enters), outward normal.
        monitor_dir: (H, W, 3) unit direction of the centre ray's final segment (the light
            travels along ``-monitor_dir``).
        n_interfaces: (H, W) long, interfaces the centre ray crosses (TIR bounces excluded).
        tir: (H, W) bool, the centre ray met total internal reflection.
        ambient: (C,) the ambient term F added to every pixel.
        monitor: the Monitor (with the pose traced). camera: the PinholeCamera traced (batch 1).

    A :class:`~torchrecon.tensor_dataclass.TensorDataclass` with batch shape ``(H, W)``:
    ``.to(device, dtype)``, ``result[rows, cols]`` crops and ``TraceResult.cat`` are generated
    from the fields (``ambient`` and ``camera`` are not indexed).
    """

    _event_dims: ClassVar[dict[str, int]] = {
        "monitor_rc": 3,
        "on_monitor": 2,
        "weight": 2,
        "background": 1,
        "front_point": 1,
        "front_normal": 1,
        "back_point": 1,
        "back_normal": 1,
        "monitor_dir": 1,
    }
    _unbatched: ClassVar[tuple[str, ...]] = ("ambient", "camera")

    monitor_rc: torch.Tensor
    on_monitor: torch.Tensor
    weight: torch.Tensor
    background: torch.Tensor
    object_mask: torch.Tensor
    hit: torch.Tensor
    depth: torch.Tensor
    front_point: torch.Tensor
    front_normal: torch.Tensor
    back_point: torch.Tensor
    back_normal: torch.Tensor
    monitor_dir: torch.Tensor
    n_interfaces: torch.Tensor
    tir: torch.Tensor
    ambient: torch.Tensor
    monitor: object
    camera: PinholeCamera

    # ----------------------------------------------------------------- sizes
    @property
    def height(self) -> int:
        return int(self.weight.shape[0])

    @property
    def width(self) -> int:
        return int(self.weight.shape[1])

    @property
    def channels(self) -> int:
        return int(self.weight.shape[2])

    @property
    def samples(self) -> int:
        return int(self.weight.shape[3])

    # ----------------------------------------------------------------- ground truth
    def rho(self) -> torch.Tensor:
        """(H, W, C) total transport weight of the monitor in each pixel (1 for a direct view)."""
        return self.weight.sum(-1)

    def screen_points(self) -> torch.Tensor:
        """(H, W, C, 2) weight-averaged continuous monitor (row, col); 0 where ``rho() == 0``."""
        r = self.rho()
        num = (self.weight[..., None] * self.monitor_rc).sum(-2)
        return torch.where(
            (r > 0)[..., None], num / r.clamp_min(1e-30)[..., None], torch.zeros_like(num)
        )

    def landing_pixels(self) -> torch.Tensor:
        """(H, W, C, S, 2) long: the monitor pixel (row, col) each sample lands in (nearest,
        clamped to the screen; meaningful where ``on_monitor``)."""
        rc = torch.round(self.monitor_rc).long()
        r = rc[..., 0].clamp(0, self.monitor.n_rows - 1)
        c = rc[..., 1].clamp(0, self.monitor.n_cols - 1)
        return torch.stack([r, c], -1)

    def line_transport(self, axis: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Ground-truth separable transport for one monitor axis.

        Args:
            axis: ``"row"`` (index = row of the landing pixel) or ``"col"``.

        Returns:
            ``index (H, W, C, S)`` long and ``weight (H, W, C, S)``; index 0 where the weight is 0.
        """
        a = _axis_index(axis)
        idx = self.landing_pixels()[..., a]
        idx = torch.where(self.on_monitor, idx, torch.zeros_like(idx))
        return idx, self.weight

    # ----------------------------------------------------------------- rendering
    def _gather_render(
        self,
        emitted: torch.Tensor,
        index: torch.Tensor,
        noise_sigma: float,
        generator: torch.Generator | None,
        clip: bool = True,
        budget: int = 1 << 23,
    ) -> torch.Tensor:
        """emitted (T, M, C), index (H, W, C, S) into M -> (T, H, W, C)."""
        T, M, C = emitted.shape
        H, W, Cw, S = self.weight.shape
        if C != Cw:
            raise ShapeError(f"monitor image: expected {Cw} channels, found {C}")
        dt = emitted.dtype
        P = H * W
        wt = self.weight.reshape(P, C, S).to(dtype=dt, device=emitted.device)
        ix = index.reshape(P, C, S).to(emitted.device)
        out = torch.empty(T, P, C, dtype=dt, device=emitted.device)
        # per channel: out[t, p] = sum_s w[p, s] * emitted[t, index[p, s]], as an embedding-bag
        # sum over a table (M, T) of monitor pixels (or lines); chunked over T and pixels
        tchunk = max(1, min(T, (1 << 24) // max(1, M)))
        pchunk = max(1, budget // max(1, tchunk * S))
        for c in range(C):
            for t0 in range(0, T, tchunk):
                table = emitted[t0 : t0 + tchunk, :, c].T.contiguous()  # (M, t)
                for p0 in range(0, P, pchunk):
                    o = torch.nn.functional.embedding_bag(
                        ix[p0 : p0 + pchunk, c],
                        table,
                        per_sample_weights=wt[p0 : p0 + pchunk, c],
                        mode="sum",
                    )  # (p, t)
                    out[t0 : t0 + tchunk, p0 : p0 + pchunk, c] = o.T
        out = out.reshape(T, H, W, C)
        return _sensor(out, self.ambient, self.background, noise_sigma, generator, clip)

    def render(
        self,
        monitor_images: torch.Tensor,
        noise_sigma: float = 0.0,
        generator: torch.Generator | None = None,
        clip: bool = True,
    ) -> torch.Tensor:
        """Linear camera images for monitor images.

        Args:
            monitor_images: ``(T, n_rows, n_cols, C)`` or ``(n_rows, n_cols, C)`` display values
                in [0, 1] (the monitor emits ``brightness * value ** gamma``); uint8 and uint16
                images are scaled by 1/255 and 1/65535.
            noise_sigma: std of additive Gaussian camera noise (fraction of white).
            generator: random generator of the noise.
            clip: saturate to [0, 1] (after the noise, as a sensor does); ``False`` returns the
                unclipped radiance, e.g. to add noise drawn elsewhere before saturating once.

        Returns:
            ``(T, H, W, C)`` (or ``(H, W, C)``) linear images clipped to [0, 1]; dtype of the
            monitor images (float32 for integer input), on their device.
        """
        single, em = _emitted_images(self.monitor, self.channels, monitor_images)
        lp = self.landing_pixels()
        index = lp[..., 0] * self.monitor.n_cols + lp[..., 1]
        out = self._gather_render(em, index, noise_sigma, generator, clip)
        return out[0] if single else out

    def render_lines(
        self,
        values: torch.Tensor,
        axis: str,
        noise_sigma: float = 0.0,
        generator: torch.Generator | None = None,
        clip: bool = True,
    ) -> torch.Tensor:
        """Fast render of patterns constant along one monitor axis.

        Args:
            values: ``(T, L, C)`` display values; ``axis="row"``: L = n_rows and monitor pixel
                (r, c) shows ``values[:, r]``; ``axis="col"``: L = n_cols, pixel (r, c) shows
                ``values[:, c]``. ``(L, C)`` is accepted for a single pattern.
            axis: ``"row"`` or ``"col"``.

        Returns:
            ``(T, H, W, C)`` (or ``(H, W, C)``), the same as :meth:`render` of the full images.
        """
        a, single, em = _emitted_lines(self.monitor, self.channels, values, axis)
        index = self.landing_pixels()[..., a]
        out = self._gather_render(em, index, noise_sigma, generator, clip)
        return out[0] if single else out

    # ----------------------------------------------------------------- io
    def as_dict(self) -> dict:
        """Tensors and scalars for saving (e.g. ``numpy.savez``): every tensor field plus the
        monitor and camera parameters (``monitor_*``, ``camera_*``)."""
        d: dict = {name: getattr(self, name) for name in _TENSOR_FIELDS}
        m = self.monitor
        d.update(
            monitor_n_rows=m.n_rows,
            monitor_n_cols=m.n_cols,
            monitor_width_m=m.width_m,
            monitor_height_m=m.height_m,
            monitor_T_world_monitor=m.T_world_monitor,
            monitor_gamma=m.gamma,
            monitor_brightness=m.brightness,
            camera_K=self.camera.K[0],
            camera_T_world_cam=self.camera.T_world_cam[0],
            camera_width=self.camera.width,
            camera_height=self.camera.height,
        )
        return d

    @classmethod
    def from_dict(cls, d: dict, monitor=None, camera: PinholeCamera | None = None) -> TraceResult:
        """Inverse of :meth:`as_dict` (arrays may be numpy). ``monitor``/``camera`` default to the
        ones stored in ``d``."""
        from torchrecon.errors import FormatError
        from torchrecon.sim.scenes import Monitor

        missing = [k for k in _TENSOR_FIELDS if k not in d]
        if missing:
            raise FormatError(f"trace result: missing field(s) {', '.join(missing)}")
        t = {k: torch.as_tensor(d[k]) for k in _TENSOR_FIELDS}
        if monitor is None:
            monitor = Monitor(
                n_rows=int(d["monitor_n_rows"]),
                n_cols=int(d["monitor_n_cols"]),
                width_m=float(d["monitor_width_m"]),
                height_m=float(d["monitor_height_m"]),
                T_world_monitor=torch.as_tensor(d["monitor_T_world_monitor"]),
                gamma=float(d["monitor_gamma"]),
                brightness=float(d["monitor_brightness"]),
            )
        if camera is None:
            camera = PinholeCamera(
                torch.as_tensor(d["camera_K"]),
                torch.as_tensor(d["camera_T_world_cam"]),
                int(d["camera_width"]),
                int(d["camera_height"]),
            )
        return cls(**t, monitor=monitor, camera=camera)


#: the tensor fields of :class:`TraceResult` (what :meth:`TraceResult.as_dict` saves)
_TENSOR_FIELDS = tuple(
    f.name for f in dataclasses.fields(TraceResult) if f.name not in ("monitor", "camera")
)


def _axis_index(axis: str) -> int:
    if axis == "row":
        return 0
    if axis == "col":
        return 1
    raise ShapeError(f"axis: expected 'row' or 'col', found {axis!r}")


def _emitted_images(monitor, channels: int, monitor_images: torch.Tensor):
    """``(single, emitted (T, n_rows n_cols, C))``: the light monitor images ``(T, n_rows,
    n_cols, C)`` (or one ``(n_rows, n_cols, C)``: ``single``) emit, checked and scaled."""
    single = monitor_images.dim() == 3
    imgs = monitor_images[None] if single else monitor_images
    check_shape(imgs, f"T {monitor.n_rows} {monitor.n_cols} {channels}", "monitor_images")
    imgs = to_unit_float_tensor(imgs, "monitor values")
    return single, monitor.emitted(imgs).reshape(imgs.shape[0], -1, channels)


def _emitted_lines(monitor, channels: int, values: torch.Tensor, axis: str):
    """``(axis index, single, emitted (T, L, C))``: the light line values ``(T, L, C)`` (or one
    ``(L, C)``: ``single``) of monitor axis ``axis`` emit, checked and scaled."""
    a = _axis_index(axis)
    L = monitor.n_rows if a == 0 else monitor.n_cols
    single = values.dim() == 2
    vals = values[None] if single else values
    check_shape(vals, f"T {L} {channels}", f"values (axis={axis})")
    return a, single, monitor.emitted(to_unit_float_tensor(vals, "monitor values"))


def _sensor(
    radiance: torch.Tensor,
    ambient: torch.Tensor,
    background: torch.Tensor,
    noise_sigma: float,
    generator: torch.Generator | None,
    clip: bool,
) -> torch.Tensor:
    """The sensor's part of a render, ``(T, H, W, C) -> (T, H, W, C)``: the monitor's light
    ``radiance`` plus the ambient ``(C,)`` and background ``(H, W, C)`` terms, then Gaussian
    noise of std ``noise_sigma``, then one saturation to [0, 1] (``clip``)."""
    dt, dev = radiance.dtype, radiance.device
    out = radiance + (ambient.to(dt).to(dev) + background.to(dt).to(dev))
    if noise_sigma > 0:
        # drawn where the generator lives (a CPU generator may serve CUDA outputs)
        gen_device = generator.device if generator is not None else dev
        noise = torch.randn(out.shape, generator=generator, dtype=dt, device=gen_device)
        out = out + noise_sigma * noise.to(dev)
    # the sensor adds noise first and saturates once
    return out.clamp(0.0, 1.0) if clip else out


# ============================================================================ dense footprints
@dataclass
class FootprintTrace:
    """One camera view integrated densely: every pixel-channel's light as a list of monitor
    pixels and weights (compressed sparse rows), from an adaptively supersampled trace
    (:meth:`torchrecon.sim.scenes.Scene.trace_footprints`).

    Where :class:`TraceResult` keeps ``S`` samples for every pixel, this keeps, for each of the
    ``H W C`` pixel-channels, the distinct monitor pixels its samples landed in, each with the
    summed weight of those samples (already divided by the pixel's own sample count) and their
    weight-averaged continuous landing point. A monitor pixel is a uniform emitter, so merging
    the samples of one monitor pixel changes no rendered value; pixels whose samples spread
    widely over the monitor were traced with many more samples than the others.

    Attributes:
        offsets: ``(H W C,)`` long, first entry of each pixel-channel (pixel-channel ``p C + c``
            of pixel ``p = y W + x``); its entries run to the next offset (or ``N``).
        pixel: ``(N,)`` long, landing monitor pixel ``row * n_cols + col`` of each entry.
        weight: ``(N,)`` transport weight of the entry (``rho`` of the pixel-channel is their sum).
        rc: ``(N, 2)`` weight-averaged continuous landing (row, col) of the entry's samples.
        background: ``(H, W, C)`` radiance of the samples that end elsewhere (divided by S).
        object_mask: ``(H, W)`` fraction of the pixel's samples whose first hit is an object.
        samples: ``(H, W)`` long, samples traced for the pixel (its final supersampling level).
        ambient: ``(C,)``; monitor: the Monitor (pose traced); camera: the PinholeCamera.
    """

    offsets: torch.Tensor
    pixel: torch.Tensor
    weight: torch.Tensor
    rc: torch.Tensor
    background: torch.Tensor
    object_mask: torch.Tensor
    samples: torch.Tensor
    ambient: torch.Tensor
    monitor: object
    camera: PinholeCamera

    def __post_init__(self) -> None:
        dims = check_shape(self.background, "H W C", "FootprintTrace.background")
        check_shape(self.object_mask, "H W", "FootprintTrace.object_mask", dict(dims))
        check_shape(self.samples, "H W", "FootprintTrace.samples", dict(dims))
        check_shape(self.offsets, "P", "FootprintTrace.offsets", {"P": self.background.numel()})
        n = check_shape(self.pixel, "N", "FootprintTrace.pixel")
        check_shape(self.weight, "N", "FootprintTrace.weight", n)
        check_shape(self.rc, "N 2", "FootprintTrace.rc", n)

    # ----------------------------------------------------------------- sizes
    @property
    def height(self) -> int:
        return int(self.background.shape[0])

    @property
    def width(self) -> int:
        return int(self.background.shape[1])

    @property
    def channels(self) -> int:
        return int(self.background.shape[2])

    def counts(self) -> torch.Tensor:
        """``(H W C,)`` long, entries per pixel-channel."""
        ends = torch.cat([self.offsets[1:], self.offsets.new_tensor([self.pixel.numel()])])
        return ends - self.offsets

    def _entry_pc(self) -> torch.Tensor:
        """``(N,)`` long, the pixel-channel of every entry."""
        pc = torch.arange(self.offsets.numel(), device=self.offsets.device)
        return torch.repeat_interleave(pc, self.counts())

    # ----------------------------------------------------------------- ground truth
    def rho(self) -> torch.Tensor:
        """``(H, W, C)`` total transport weight of the monitor in each pixel-channel."""
        out = torch.zeros(self.offsets.numel(), dtype=self.weight.dtype, device=self.weight.device)
        out.index_add_(0, self._entry_pc(), self.weight)
        return out.reshape(self.background.shape)

    def screen_points(self) -> torch.Tensor:
        """``(H, W, C, 2)`` weight-averaged continuous monitor (row, col); 0 where ``rho == 0``."""
        pc = self._entry_pc()
        num = torch.zeros(self.offsets.numel(), 2, dtype=self.rc.dtype, device=self.rc.device)
        num.index_add_(0, pc, self.weight[:, None] * self.rc)
        r = self.rho().reshape(-1)
        out = torch.where(
            (r > 0)[:, None], num / r.clamp_min(1e-30)[:, None], torch.zeros_like(num)
        )
        return out.reshape(*self.background.shape, 2)

    def footprint_lines(self, axis: str) -> torch.Tensor:
        """``(H, W, C)`` long: distinct monitor lines (rows for ``"row"``, columns for ``"col"``)
        that the pixel-channel's light comes from (its footprint's extent in lines per axis)."""
        a = _axis_index(axis)
        nc = self.monitor.n_cols
        line = self.pixel // nc if a == 0 else self.pixel % nc
        n_lines = self.monitor.n_rows if a == 0 else nc
        key = torch.unique(self._entry_pc() * n_lines + line)
        out = torch.bincount(key // n_lines, minlength=self.offsets.numel())
        return out.reshape(self.background.shape)

    def crop_rows(self, a: int, b: int, step: int = 1) -> FootprintTrace:
        """The camera rows ``a:b:step`` (every per-pixel field and their entries)."""
        H, W, C = self.background.shape
        rows = torch.arange(H, device=self.offsets.device)[a:b:step]
        pcs = (rows[:, None] * (W * C) + torch.arange(W * C, device=rows.device)[None]).reshape(-1)
        cnt = self.counts()[pcs]
        starts = self.offsets[pcs]
        new_off = torch.cumsum(cnt, 0) - cnt
        total = int(cnt.sum())
        pos = torch.arange(total, device=rows.device)
        take = torch.repeat_interleave(starts - new_off, cnt) + pos
        return FootprintTrace(
            offsets=new_off,
            pixel=self.pixel[take],
            weight=self.weight[take],
            rc=self.rc[take],
            background=self.background[a:b:step],
            object_mask=self.object_mask[a:b:step],
            samples=self.samples[a:b:step],
            ambient=self.ambient,
            monitor=self.monitor,
            camera=self.camera,
        )

    # ----------------------------------------------------------------- rendering
    def _gather_render(
        self,
        emitted: torch.Tensor,
        entry_index: torch.Tensor,
        noise_sigma: float,
        generator: torch.Generator | None,
        clip: bool,
    ) -> torch.Tensor:
        """emitted ``(T, M, C)``, entry_index ``(N,)`` into M -> ``(T, H, W, C)``."""
        T, M, C = emitted.shape
        H, W, Cw = self.background.shape
        if C != Cw:
            raise ShapeError(f"monitor image: expected {Cw} channels, found {C}")
        dt, dev = emitted.dtype, emitted.device
        chan = (self._entry_pc() % C).to(dev)
        idx = chan * M + entry_index.to(dev)
        wt = self.weight.to(dtype=dt, device=dev)
        off = self.offsets.to(dev)
        out = torch.empty(T, H * W * C, dtype=dt, device=dev)
        tchunk = max(1, min(T, (1 << 24) // max(1, M * C)))
        for t0 in range(0, T, tchunk):
            t1 = min(T, t0 + tchunk)
            table = emitted[t0:t1].permute(2, 1, 0).reshape(C * M, t1 - t0).contiguous()
            o = torch.nn.functional.embedding_bag(
                idx, table, off, mode="sum", per_sample_weights=wt
            )  # (H W C, t)
            out[t0:t1] = o.T
        out = out.reshape(T, H, W, C)
        return _sensor(out, self.ambient, self.background, noise_sigma, generator, clip)

    def render(
        self,
        monitor_images: torch.Tensor,
        noise_sigma: float = 0.0,
        generator: torch.Generator | None = None,
        clip: bool = True,
    ) -> torch.Tensor:
        """Linear camera images for monitor images, as :meth:`TraceResult.render`.

        Args:
            monitor_images: ``(T, n_rows, n_cols, C)`` or ``(n_rows, n_cols, C)`` display values.
            noise_sigma, generator, clip: as :meth:`TraceResult.render`.

        Returns:
            ``(T, H, W, C)`` (or ``(H, W, C)``) linear images.
        """
        single, em = _emitted_images(self.monitor, self.channels, monitor_images)
        out = self._gather_render(em, self.pixel, noise_sigma, generator, clip)
        return out[0] if single else out

    def render_lines(
        self,
        values: torch.Tensor,
        axis: str,
        noise_sigma: float = 0.0,
        generator: torch.Generator | None = None,
        clip: bool = True,
    ) -> torch.Tensor:
        """Fast render of patterns constant along one monitor axis, as
        :meth:`TraceResult.render_lines`: ``values (T, L, C)`` -> ``(T, H, W, C)``."""
        a, single, em = _emitted_lines(self.monitor, self.channels, values, axis)
        nc = self.monitor.n_cols
        line = self.pixel // nc if a == 0 else self.pixel % nc
        out = self._gather_render(em, line, noise_sigma, generator, clip)
        return out[0] if single else out


__all__ = ["TraceResult", "RayBatchResult", "FootprintTrace", "trace_rays"]
