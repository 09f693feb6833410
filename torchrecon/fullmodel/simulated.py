"""The fast path from a virtual-lab turntable scene to the full model's inputs.

:func:`simulate_turntable` traces every view of a scene with a turntable once with the virtual
lab's tracer (pixel-centre rays, no rendered frames, no matting) and returns what a turntable
capture would give after matting: per view the silhouette, the camera in the object frame and
the surface stage's :class:`~torchrecon.surface.RayCorrespondences` from the screen points at
two monitor positions, plus the ground-truth mesh. It is the input of the full-model benchmark
and tests; a real capture goes through ``simulate`` / ``matte`` / ``surface`` instead.

How each piece is made (docs/virtual_lab.md, "Turntable scenes"):

- the pixel-centre ray of every pixel of every view that meets the object's bounding sphere is
  traced through the turned object with the monitor at position 0
  (:func:`torchrecon.sim.tracer.trace_rays`, in float64 by default); the others see the
  monitor directly (with opaque things in the scene every ray is traced);
- the ray that finally leaves the object (through the last exit point, along the final
  direction; the camera ray itself for pixels that miss the object) is met with the monitor's
  plane at each position: the two screen points ``(row, col)``. A pixel has them where the ray
  ends on the monitor's active area at both positions without total internal reflection;
- ``noise_px`` adds Gaussian noise (standard deviation in monitor pixels, per coordinate) to
  the screen points, as a matte's error would, from a generator seeded by ``(seed, view)``;
- :meth:`RayCorrespondences.from_screen_points` turns the screen points into incident rays in
  the object frame, exactly as for measured data, with the silhouette as the object mask;
- the silhouette is where the pixel-centre ray hits the object first.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.inputs import TurntableViews
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.sim.scenes import Scene, load_scene
from torchrecon.sim.shapes import shape_mesh
from torchrecon.sim.tracer import trace_rays
from torchrecon.surface import RayCorrespondences

#: the shapes of the shipped turntable scenes (``configs/scenes/turntable_<name>.yaml``)
TURNTABLE_SHAPES: tuple[str, ...] = ("bowl", "saddle", "ring", "figurine", "convex", "dish")

_SCENES_DIR = Path(__file__).resolve().parents[2] / "configs" / "scenes"


def turntable_scene_path(name: str) -> Path:
    """The scene file ``configs/scenes/turntable_<name>.yaml`` of one of
    :data:`TURNTABLE_SHAPES` (in the source tree: a checkout or an editable install); an unknown
    name raises :class:`TorchreconError` listing them."""
    if name not in TURNTABLE_SHAPES:
        raise TorchreconError(
            f"turntable shape: expected one of {', '.join(TURNTABLE_SHAPES)}, found {name!r}"
        )
    path = _SCENES_DIR / f"turntable_{name}.yaml"
    if not path.is_file():
        raise TorchreconError(
            f"turntable shape {name!r}: expected the scene file {path}, found none"
        )
    return path


@dataclass
class SimulatedTurntable:
    """A simulated turntable capture, ready for the full-model stage.

    Attributes:
        views: the ``V`` views: silhouettes ``(V, H, W)`` bool, ``K (V, 3, 3)``,
            ``T_world_cam (V, 4, 4)`` in the OBJECT frame, and per view a
            :class:`RayCorrespondences` (two monitor positions).
        mesh: the ground truth, a ``trimesh.Trimesh`` in the object frame, metres, watertight,
            outward.
        ior: the object's refractive index (channel 0).
        name: the scene's name.
        angles: the ``V`` turntable angles (radians).
        n_interfaces: ``(V, H, W)`` long, interfaces the pixel-centre ray crossed (2 for a
            simple front/back pair; more where the ray left and re-entered the object).
        seconds: wall time of the trace and the conversion (s).
    """

    views: TurntableViews
    mesh: object
    ior: float
    name: str
    angles: list[float] = field(default_factory=list)
    n_interfaces: torch.Tensor | None = None
    seconds: float = 0.0


def _resized(cam: PinholeCamera, size: int) -> PinholeCamera:
    """The camera at ``size x size`` pixels with the same field of view (pixel centres at
    integers: ``c' = (c + 0.5) s - 0.5``)."""
    sx, sy = size / cam.width, size / cam.height
    K = cam.K.clone()
    K[:, 0, 0] *= sx
    K[:, 0, 1] *= sx
    K[:, 0, 2] = (K[:, 0, 2] + 0.5) * sx - 0.5
    K[:, 1, 1] *= sy
    K[:, 1, 2] = (K[:, 1, 2] + 0.5) * sy - 0.5
    return PinholeCamera(K, cam.T_world_cam, size, size)


def _checked_scene(scene: str | os.PathLike | Scene) -> Scene:
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    rig = scene.rig
    if rig.turntable is None:
        raise TorchreconError(
            f"simulate_turntable: expected a scene with a turntable, found none in {scene.name!r}"
        )
    if len(rig.monitor_positions) < 2:
        raise TorchreconError(
            f"simulate_turntable: expected two monitor positions in scene {scene.name!r}, "
            f"found {len(rig.monitor_positions)}"
        )
    if len(scene.objects) != 1:
        raise TorchreconError(
            f"simulate_turntable: expected one transparent object in scene {scene.name!r}, "
            f"found {len(scene.objects)}"
        )
    return scene


def _view_generator(seed: int, view: int) -> torch.Generator:
    state = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(view)]).generate_state(1)
    return torch.Generator().manual_seed(int(state[0]))


def _plane_hits(
    o: torch.Tensor, d: torch.Tensor, T_world_monitor: torch.Tensor, monitor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Monitor ``(row, col)`` ``(N, 2)`` where the rays ``o + t d`` (``t > 0``) meet the monitor
    plane at a pose, and whether they land on its emitting side's active area ``(N,)``."""
    T = T_world_monitor.to(o)
    n, p0 = T[:3, 2], T[:3, 3]
    den = d @ n
    ok = den > 1e-12  # travelling away from the viewer: toward the emitting face
    t = ((p0 - o) @ n) / torch.where(ok, den, torch.ones_like(den))
    ok = ok & (t > 0)
    rc = monitor.moved(T_world_monitor).world_to_pixel(o + t[:, None] * d)
    return rc, ok & monitor.in_active_area(rc)


def _near_sphere(o: torch.Tensor, d: torch.Tensor, c: torch.Tensor, r: float) -> torch.Tensor:
    """``(N,)`` bool: the rays ``o + t d`` (``t > 0``, unit ``d``) meet the sphere ``(c, r)``."""
    oc = o - c
    b = (oc * d).sum(-1)
    disc = b * b - ((oc * oc).sum(-1) - r * r)
    return (disc >= 0) & (-b + disc.clamp_min(0).sqrt() > 0)


def simulate_turntable(
    scene: str | os.PathLike | Scene,
    *,
    n_views: int | None = None,
    size: int | None = None,
    noise_px: float = 0.0,
    seed: int = 0,
    dtype: torch.dtype = torch.float64,
    chunk: int = 1 << 17,
) -> SimulatedTurntable:
    """Trace a turntable scene into the full model's inputs (see the module doc).

    Args:
        scene: a scene YAML path or a loaded :class:`~torchrecon.sim.scenes.Scene` with a
            turntable, two monitor positions and one transparent object whose shape has a mesh
            (a procedural or file mesh, a sphere, an ellipsoid); camera 0 is used.
        n_views: ``V`` views at angles ``2 pi k / V``; ``None``: the scene's turntable angles.
        size: square image size in pixels (the camera's field of view kept); ``None``: the
            scene's camera.
        noise_px: standard deviation (monitor pixels, per coordinate) of Gaussian noise on the
            screen points; 0 gives exact correspondences.
        seed: seed of the noise (view ``v`` draws from a generator of ``(seed, v)``).
        dtype: of the trace and of every tensor returned (float64 by default).
        chunk: rays traced at once (bounds memory).

    Returns:
        A :class:`SimulatedTurntable` (silhouettes ``(V, H, W)``, cameras and correspondences in
        the object frame, the ground-truth mesh).

    Raises:
        TorchreconError: a scene without a turntable, with fewer than two monitor positions,
            not one transparent object or one without a mesh; ``noise_px < 0``; ``n_views`` or
            ``size`` < 1.
    """
    import time

    t0 = time.perf_counter()
    if not (math.isfinite(noise_px) and noise_px >= 0):
        raise TorchreconError(f"simulate_turntable: noise_px: expected >= 0, found {noise_px}")
    if n_views is not None and int(n_views) < 1:
        raise TorchreconError(f"simulate_turntable: n_views: expected >= 1, found {n_views}")
    if size is not None and int(size) < 1:
        raise TorchreconError(f"simulate_turntable: size: expected >= 1 pixel, found {size}")
    scene = _checked_scene(scene)
    obj = scene.objects[0]
    mesh = shape_mesh(obj.shape)
    if mesh is None:
        raise TorchreconError(
            f"simulate_turntable: expected an object with a mesh (mesh, procedural solid, sphere, "
            f"ellipsoid) in scene {scene.name!r}, found a {type(obj.shape).__name__}"
        )
    rig = scene.rig
    tt = rig.turntable
    angles = (
        list(tt.angles)
        if n_views is None
        else [2 * math.pi * k / int(n_views) for k in range(int(n_views))]
    )
    cam = rig.cameras[0]
    if size is not None:
        cam = _resized(cam, int(size))
    cam = cam.to(dtype=dtype)
    H, W = cam.height, cam.width
    mon = rig.monitor
    T_mon = [rig.monitor_positions[0], rig.monitor_positions[1]]
    media = scene._media(dtype, torch.device("cpu"))
    o_cam, d_cam = cam.pixel_rays()
    o_cam, d_cam = o_cam.reshape(-1, 3), d_cam.reshape(-1, 3)
    axis = tt.axis.to(dtype=dtype)

    # rays that miss the object's bounding sphere see the monitor directly: only the others
    # are traced (with opaque things in the scene, every ray is)
    verts = torch.as_tensor(np.asarray(mesh.vertices), dtype=dtype)
    c_obj = 0.5 * (verts.min(0).values + verts.max(0).values)
    r_obj = float((verts - c_obj).norm(dim=-1).max()) * 1.001 + 1e-4
    N = H * W
    sil, Ks, Ts, corr, n_int = [], [], [], [], []
    for v, a in enumerate(angles):
        T_tt = axis.T_world_obj(float(a))
        c_world = T_tt[:3, :3] @ c_obj + T_tt[:3, 3]
        sel = _near_sphere(o_cam, d_cam, c_world, r_obj) if not scene.opaque else None
        idx = torch.arange(N) if sel is None else sel.nonzero()[:, 0]
        hit = torch.zeros(N, dtype=torch.bool)
        nint = torch.zeros(N, dtype=torch.long)
        tir = torch.zeros(N, dtype=torch.bool)
        back = torch.zeros(N, 3, dtype=dtype)
        fdir = d_cam.clone()
        on0 = _plane_hits(o_cam, d_cam, T_mon[0], mon)[1]
        for s0 in range(0, idx.numel(), chunk):
            ii = idx[s0 : s0 + chunk]
            r = trace_rays(
                o_cam[ii],
                d_cam[ii],
                objects=scene.objects,
                opaque=scene.opaque,
                monitor=rig.monitor_at(0),
                ior=media.ior[:, 0],
                absorption=media.absorb[:, :1],
                environment=media.env[:1],
                tir=scene.tir,
                max_bounces=scene.max_bounces,
                T_turntable=T_tt if a != 0.0 else None,
            )
            hit[ii], nint[ii], tir[ii] = r.first_hit_object, r.n_interfaces, r.tir
            back[ii], fdir[ii], on0[ii] = r.back_point, r.final_dir, r.on_monitor
        # the line the light arrives on: from the last exit point (the camera for direct views)
        crossed = nint > 0
        origin = torch.where(crossed[:, None], back, o_cam)
        sps, ons = [], []
        for T in T_mon:
            rc, on = _plane_hits(origin, fdir, T, mon)
            sps.append(rc)
            ons.append(on)
        ok = on0 & ons[0] & ons[1] & ~tir & (nint % 2 == 0)
        if noise_px > 0:
            g = _view_generator(seed, v)
            noise = torch.randn((2, H * W, 2), generator=g, dtype=dtype)
            sps = [sp + noise_px * noise[k] for k, sp in enumerate(sps)]
        T_obj_world = axis.T_obj_world(float(a))
        silhouette = hit.reshape(H, W)
        c = RayCorrespondences.from_screen_points(
            sps[0].reshape(H, W, 2),
            sps[1].reshape(H, W, 2),
            cam,
            mon,
            T_mon[0],
            T_mon[1],
            valid=ok.reshape(H, W),
            object_mask=silhouette,
            T_obj_world=T_obj_world,
            turntable_angle=float(a),
            axis_point=axis.point,
            axis_dir=axis.dir,
        )
        sil.append(silhouette)
        Ks.append(cam.K[0])
        Ts.append(c.camera.T_world_cam[0])
        corr.append(c)
        n_int.append(nint.reshape(H, W))
    views = TurntableViews(
        torch.stack(sil),
        torch.stack(Ks),
        torch.stack(Ts),
        corr,
        names=[f"view_{v:03d}" for v in range(len(angles))],
    )
    return SimulatedTurntable(
        views=views,
        mesh=mesh,
        ior=float(obj.ior[0]),
        name=scene.name,
        angles=[float(a) for a in angles],
        n_interfaces=torch.stack(n_int),
        seconds=time.perf_counter() - t0,
    )


__all__ = ["SimulatedTurntable", "simulate_turntable", "TURNTABLE_SHAPES", "turntable_scene_path"]
