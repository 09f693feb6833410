"""Exact ray-ray correspondences for analytic glass shapes, independent of the virtual lab.

This is a small, self-contained two-refraction tracer used by the tests and the benchmark to
produce correspondences whose answer is known to machine precision: a pinhole camera looks at
one homogeneous object (an implicit surface ``f(x) < 0`` inside), behind which a monitor plane
stands at two positions; the object may be turned about a vertical turntable axis (the back
view is the object turned by ``pi``). Every quantity is returned in the *object frame* (the
world frame at turntable angle 0), which is the frame the surface stage works in.

Shapes (each an implicit function with an analytic or autograd gradient):

- ``sphere``: ``|x - c| - R``;
- ``ellipsoid``: ``|(x - c) / radii| - 1`` in the ellipsoid's rotated frame;
- ``blob``: a star-shaped, asymmetric surface ``|x - c| - R (1 + sum_k a_k m_k(u))`` where ``u``
  is the unit direction from the centre and ``m_k`` are low-order monomials; it has no
  symmetry plane, so it exercises the method beyond spheres.

Intersections are found by marching ``n_march`` steps along the ray inside the bounding sphere to
bracket the first sign change, then bisection to float64 precision (batched over all rays).
Pixels whose path does not refract exactly twice (misses, total internal reflection, a ray that
re-enters the object, a monitor miss) are invalid.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import torch

from torchrecon.errors import ShapeError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.optics import refract
from torchrecon.geometry.transforms import look_at
from torchrecon.geometry.turntable import TurntableAxis


# ----------------------------------------------------------------------------- shapes
@dataclass
class ImplicitShape:
    """An implicit solid: ``f (N, 3) -> (N,)``, negative inside; ``radius`` bounds it about
    ``center``; ``diameter`` is the object's largest extent (for relative metrics)."""

    name: str
    f: Callable[[torch.Tensor], torch.Tensor]
    center: torch.Tensor
    radius: float
    diameter: float

    def normal(self, x: torch.Tensor) -> torch.Tensor:
        """Outward unit normals ``(N, 3)`` at points ``x (N, 3)`` (gradient of ``f``)."""
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(self.f(xg).sum(), xg)
        return torch.nn.functional.normalize(g, dim=-1)


def sphere(center=(0.0, 0.0, 0.0), radius: float = 0.05) -> ImplicitShape:
    c = torch.as_tensor(center, dtype=torch.float64)

    def f(x: torch.Tensor) -> torch.Tensor:
        return (x - c.to(x)).norm(dim=-1) - radius

    return ImplicitShape("sphere", f, c, radius * 1.001, 2.0 * radius)


def ellipsoid(
    center=(0.0, 0.0, 0.0), radii=(0.05, 0.04, 0.035), angles=(0.3, 0.2, 0.0)
) -> ImplicitShape:
    """An ellipsoid with semi-axes ``radii`` rotated by Euler angles (about z, then y, then x)."""
    c = torch.as_tensor(center, dtype=torch.float64)
    r = torch.as_tensor(radii, dtype=torch.float64)
    az, ay, ax = angles
    Rz = torch.tensor(
        [[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]],
        dtype=torch.float64,
    )
    Ry = torch.tensor(
        [[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]],
        dtype=torch.float64,
    )
    Rx = torch.tensor(
        [[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]],
        dtype=torch.float64,
    )
    R = Rz @ Ry @ Rx

    def f(x: torch.Tensor) -> torch.Tensor:
        q = (x - c.to(x)) @ R.to(x)  # ellipsoid frame
        return (q / r.to(x)).norm(dim=-1) - 1.0

    rmax = float(r.max())
    return ImplicitShape("ellipsoid", f, c, rmax * 1.001, 2.0 * rmax)


def blob(center=(0.0, 0.0, 0.0), radius: float = 0.045) -> ImplicitShape:
    """A smooth star-shaped asymmetric solid (no symmetry plane), about ``radius`` in size."""
    c = torch.as_tensor(center, dtype=torch.float64)
    amp = 0.12

    def rad(u: torch.Tensor) -> torch.Tensor:
        ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
        return radius * (1.0 + amp * (ux * uy + 0.8 * uz**3 + 0.6 * ux - 0.5 * uy * uz**2))

    def f(x: torch.Tensor) -> torch.Tensor:
        q = x - c.to(x)
        n = q.norm(dim=-1)
        u = q / n.clamp_min(1e-12).unsqueeze(-1)
        return n - rad(u)

    rmax = radius * (1.0 + amp * 2.9)
    # diameter: the largest extent along the axes, measured on a dense direction sample
    g = torch.randn(20000, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    u = torch.nn.functional.normalize(g, dim=-1)
    pts = u * rad(u).unsqueeze(-1)
    diam = float((pts.max(0).values - pts.min(0).values).max())
    return ImplicitShape("blob", f, c, rmax, diam)


def dented(
    center=(0.0, 0.0, 0.0),
    radius: float = 0.05,
    dent_radius: float = 0.04,
    dent_depth: float = 0.015,
) -> ImplicitShape:
    """A ball with a spherical dent on its far side at turntable angle 0 (``+y``, away from the
    camera): the surface the back view sees first is concave. The dent is the ball minus a
    sphere of ``dent_radius`` whose surface reaches ``dent_depth`` into the ball on its axis (a
    sharp crease where the two meet)."""
    c = torch.as_tensor(center, dtype=torch.float64)
    cd = c + torch.tensor([0.0, radius - dent_depth + dent_radius, 0.0], dtype=torch.float64)

    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.maximum(
            (x - c.to(x)).norm(dim=-1) - radius, dent_radius - (x - cd.to(x)).norm(dim=-1)
        )

    return ImplicitShape("dented", f, c, radius * 1.001, 2.0 * radius)


def lens(
    center=(0.0, 0.0, 0.0), aperture: float = 0.045, half_thickness: float = 0.008
) -> ImplicitShape:
    """A thin biconvex lens (the intersection of two equal spheres), its axis along ``y`` (the
    camera's view axis at turntable angle 0): ``aperture`` the rim radius, ``half_thickness``
    half of the centre thickness. Two refractions at their most fragile: short inner segments,
    a sharp rim."""
    c = torch.as_tensor(center, dtype=torch.float64)
    a, h = aperture, half_thickness
    R = (a * a + h * h) / (2.0 * h)
    off = torch.tensor([0.0, R - h, 0.0], dtype=torch.float64)
    c1, c2 = c + off, c - off

    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.maximum((x - c1.to(x)).norm(dim=-1) - R, (x - c2.to(x)).norm(dim=-1) - R)

    return ImplicitShape("lens", f, c, a * 1.001, 2.0 * a)


SHAPES = {"sphere": sphere, "ellipsoid": ellipsoid, "blob": blob, "dented": dented, "lens": lens}


# ----------------------------------------------------------------------------- rig
@dataclass
class SyntheticRig:
    """A camera, a monitor at two positions and a vertical turntable axis through ``pivot``.

    World = object frame at turntable angle 0. The camera sits at ``-camera_distance`` along
    world y looking at the pivot (+y), z up; the monitor faces the camera at
    ``monitor_distance`` behind the pivot, and its second position is ``monitor_shift`` further
    back along its normal. Monitor frame as in the virtual lab: origin at the screen centre,
    +x along columns, +y along rows (down the screen), +z away from the viewer.
    """

    width: int = 64
    height: int = 64
    fov_x: float = 0.25
    camera_distance: float = 0.6
    monitor_distance: float = 0.2
    monitor_shift: float = 0.1
    n_rows: int = 512
    n_cols: int = 512
    width_m: float = 0.4
    height_m: float = 0.4
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    dtype: torch.dtype = torch.float64
    extra: dict = field(default_factory=dict)

    @property
    def turntable(self) -> TurntableAxis:
        """The turntable axis through ``pivot`` along ``axis`` (dtype of the rig)."""
        return TurntableAxis(
            torch.as_tensor(self.pivot, dtype=self.dtype),
            torch.as_tensor(self.axis, dtype=self.dtype),
        )

    def rotation(self, angle: float) -> torch.Tensor:
        """(4, 4) ``T_world_obj``: turns the OBJECT by ``angle`` about the axis (world frame;
        the sign of :class:`~torchrecon.geometry.turntable.TurntableAxis`)."""
        return self.turntable.T_world_obj(angle)

    def camera_world(self) -> PinholeCamera:
        p = torch.as_tensor(self.pivot, dtype=self.dtype)
        eye = p + torch.tensor([0.0, -self.camera_distance, 0.0], dtype=self.dtype)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=self.dtype)
        T = look_at(eye[None], p[None], up[None])
        return PinholeCamera.from_fov(self.width, self.height, self.fov_x, T)

    def monitor_poses_world(self) -> list[torch.Tensor]:
        """``T_world_monitor`` (4, 4) for the two positions."""
        out = []
        p = torch.as_tensor(self.pivot, dtype=self.dtype)
        for d in (self.monitor_distance, self.monitor_distance + self.monitor_shift):
            T = torch.eye(4, dtype=self.dtype)
            # x along +x world (columns), y down (-z world, rows), z away from viewer (+y world)
            T[:3, 0] = torch.tensor([1.0, 0.0, 0.0], dtype=self.dtype)
            T[:3, 1] = torch.tensor([0.0, 0.0, -1.0], dtype=self.dtype)
            T[:3, 2] = torch.tensor([0.0, 1.0, 0.0], dtype=self.dtype)
            T[:3, 3] = p + torch.tensor([0.0, d, 0.0], dtype=self.dtype)
            out.append(T)
        return out

    def in_object_frame(self, angle: float) -> tuple[PinholeCamera, list[torch.Tensor]]:
        """Camera and monitor poses expressed in the object frame when the object is turned by
        ``angle``: ``T_obj_world = rotation(angle)^-1``."""
        T_obj_world = self.turntable.T_obj_world(angle)
        cam = self.camera_world()
        cam_o = PinholeCamera(cam.K, T_obj_world @ cam.T_world_cam, cam.width, cam.height)
        mons = [T_obj_world @ T for T in self.monitor_poses_world()]
        return cam_o, mons

    def pixel_to_monitor(self, rc: torch.Tensor, T_mon: torch.Tensor) -> torch.Tensor:
        pr, pc = self.height_m / self.n_rows, self.width_m / self.n_cols
        x = (rc[..., 1] - (self.n_cols - 1) / 2.0) * pc
        y = (rc[..., 0] - (self.n_rows - 1) / 2.0) * pr
        p = torch.stack([x, y, torch.zeros_like(x)], -1)
        return p @ T_mon[:3, :3].T.to(p) + T_mon[:3, 3].to(p)

    def monitor_to_pixel(self, p: torch.Tensor, T_mon: torch.Tensor) -> torch.Tensor:
        pr, pc = self.height_m / self.n_rows, self.width_m / self.n_cols
        pm = (p - T_mon[:3, 3].to(p)) @ T_mon[:3, :3].to(p)
        return torch.stack(
            [pm[..., 1] / pr + (self.n_rows - 1) / 2.0, pm[..., 0] / pc + (self.n_cols - 1) / 2.0],
            -1,
        )


# ----------------------------------------------------------------------------- tracing
def _first_crossing(
    shape: ImplicitShape,
    o: torch.Tensor,
    d: torch.Tensor,
    t0: torch.Tensor,
    t1: torch.Tensor,
    inside: bool,
    n_march: int,
    n_bisect: int = 60,
) -> tuple[torch.Tensor, torch.Tensor]:
    """First ``t`` in ``(t0, t1)`` where ``f`` changes sign (out->in if not ``inside``)."""
    N = o.shape[0]
    s = torch.linspace(0.0, 1.0, n_march + 1, dtype=o.dtype, device=o.device)
    ts = t0[:, None] + (t1 - t0)[:, None] * s[None]  # (N, M+1)
    x = o[:, None] + ts[..., None] * d[:, None]
    fv = shape.f(x.reshape(-1, 3)).reshape(N, -1)
    sign = fv < 0 if not inside else fv > 0
    # first index k>=1 with sign True
    idx = torch.arange(n_march + 1, device=o.device).expand(N, -1)
    cand = torch.where(sign[:, 1:], idx[:, 1:], n_march + 1)
    k = cand.min(dim=1).values
    found = k <= n_march
    k = k.clamp(max=n_march)
    lo = torch.gather(ts, 1, (k - 1)[:, None]).squeeze(1)
    hi = torch.gather(ts, 1, k[:, None]).squeeze(1)
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        fm = shape.f(o + mid[:, None] * d)
        crossed = fm < 0 if not inside else fm > 0
        hi = torch.where(crossed, mid, hi)
        lo = torch.where(crossed, lo, mid)
    return 0.5 * (lo + hi), found


@dataclass
class SyntheticView:
    """Exact correspondences and ground truth of one view, all ``(H, W, ...)`` in the object
    frame. ``screen_points[k]`` are the monitor (row, col) at position ``k``."""

    camera: PinholeCamera
    monitor_poses: list[torch.Tensor]
    screen_points: list[torch.Tensor]
    valid: torch.Tensor
    object_mask: torch.Tensor
    front_point: torch.Tensor
    front_normal: torch.Tensor
    back_point: torch.Tensor
    back_normal: torch.Tensor
    in_dir: torch.Tensor
    depth: torch.Tensor
    angle: float


def trace_view(
    shape: ImplicitShape,
    rig: SyntheticRig,
    ior: float = 1.5,
    angle: float = 0.0,
    n_march: int = 96,
) -> SyntheticView:
    """Trace every pixel centre of the camera through ``shape`` (object turned by ``angle``).

    Returns a :class:`SyntheticView` with ``(H, W, 2)`` screen points at both monitor positions,
    ``(H, W)`` masks and ``(H, W, 3)`` ground-truth points/normals (object frame).
    """
    if ior <= 1.0:
        raise ShapeError(f"ior: expected a glass-like index > 1, found {ior}")
    cam, mons = rig.in_object_frame(angle)
    H, W = cam.height, cam.width
    o, d = cam.pixel_rays()
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    c = shape.center.to(o)
    # bounding sphere
    oc = o - c
    b = (oc * d).sum(-1)
    disc = b * b - ((oc * oc).sum(-1) - shape.radius**2)
    hit_bs = disc > 0
    sq = torch.sqrt(disc.clamp_min(0))
    t_near, t_far = (-b - sq).clamp_min(0), -b + sq
    tf, hit = _first_crossing(shape, o, d, t_near, t_far, inside=False, n_march=n_march)
    hit = hit & hit_bs
    F = o + tf[:, None] * d
    nF = shape.normal(F)
    d1, tir1 = refract(d, nF, 1.0 / ior)
    # exit: march from F (just inside) to the far side of the bounding sphere
    Fi = F + 1e-9 * d1
    oc2 = Fi - c
    b2 = (oc2 * d1).sum(-1)
    disc2 = (b2 * b2 - ((oc2 * oc2).sum(-1) - shape.radius**2)).clamp_min(0)
    t_far2 = -b2 + torch.sqrt(disc2)
    tb, found_b = _first_crossing(
        shape, Fi, d1, torch.zeros_like(t_far2), t_far2, inside=True, n_march=n_march
    )
    B = Fi + tb[:, None] * d1
    nB = shape.normal(B)
    d2, tir2 = refract(d1, nB, ior)
    # the outgoing ray must not re-enter the object
    Bo = B + 1e-9 * d2
    oc3 = Bo - c
    b3 = (oc3 * d2).sum(-1)
    disc3 = b3 * b3 - ((oc3 * oc3).sum(-1) - shape.radius**2)
    t_far3 = (-b3 + torch.sqrt(disc3.clamp_min(0))).clamp_min(0)
    s = torch.linspace(0.0, 1.0, n_march + 1, dtype=o.dtype, device=o.device)[1:]
    xs = Bo[:, None] + (t_far3[:, None] * s[None])[..., None] * d2[:, None]
    reenter = (shape.f(xs.reshape(-1, 3)).reshape(xs.shape[:2]) < 0).any(1) & (disc3 > 0)
    # monitor hits
    sps = []
    on = torch.ones_like(hit)
    for T in mons:
        n = T[:3, 2].to(o)
        p0 = T[:3, 3].to(o)
        den = (d2 * n).sum(-1)
        t = ((p0 - B) * n).sum(-1) / torch.where(den.abs() > 1e-12, den, torch.ones_like(den))
        q = B + t[:, None] * d2
        rc = rig.monitor_to_pixel(q, T)
        inside = (
            (den > 1e-12)
            & (rc[:, 0] >= -0.5)
            & (rc[:, 0] <= rig.n_rows - 0.5)
            & (rc[:, 1] >= -0.5)
            & (rc[:, 1] <= rig.n_cols - 0.5)
        )
        on = on & inside
        sps.append(rc)
    valid = hit & found_b & ~tir1 & ~tir2 & ~reenter & on
    z = cam.world_to_camera(F[None])[0, :, 2]

    def grid(x: torch.Tensor) -> torch.Tensor:
        return x.reshape(H, W, *x.shape[1:])

    vm = valid[:, None]
    zero3 = torch.zeros_like(F)
    return SyntheticView(
        camera=cam,
        monitor_poses=mons,
        screen_points=[grid(torch.where(vm, rc, torch.zeros_like(rc))) for rc in sps],
        valid=grid(valid),
        object_mask=grid(hit),
        front_point=grid(torch.where(hit[:, None], F, zero3)),
        front_normal=grid(torch.where(hit[:, None], nF, zero3)),
        back_point=grid(torch.where(vm, B, zero3)),
        back_normal=grid(torch.where(vm, nB, zero3)),
        in_dir=grid(torch.where(vm, -d2, zero3)),
        depth=grid(torch.where(hit, z, torch.zeros_like(z))),
        angle=float(angle),
    )


def with_direct_views(view: SyntheticView, rig: SyntheticRig) -> SyntheticView:
    """The view with screen points also where the camera sees the monitor directly (pixel rays
    that miss the object, continued straight to each monitor position), as a real capture's
    mattes have them: ``valid`` then covers those pixels too (``object_mask`` is unchanged)."""
    o, d = view.camera.pixel_rays()
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    H, W = view.camera.height, view.camera.width
    bg = ~view.object_mask.reshape(-1)
    sps, on = [], bg.clone()
    for T, sp in zip(view.monitor_poses, view.screen_points, strict=True):
        n = T[:3, 2].to(o)
        den = (d * n).sum(-1)
        t = ((T[:3, 3].to(o) - o) * n).sum(-1) / torch.where(
            den.abs() > 1e-12, den, torch.ones_like(den)
        )
        rc = rig.monitor_to_pixel(o + t[:, None] * d, T)
        on = on & (den > 1e-12) & (rc[:, 0] >= -0.5) & (rc[:, 0] <= rig.n_rows - 0.5)
        on = on & (rc[:, 1] >= -0.5) & (rc[:, 1] <= rig.n_cols - 0.5)
        sps.append((rc, sp.reshape(-1, 2)))
    out = [torch.where(on[:, None], rc, sp).reshape(H, W, 2) for rc, sp in sps]
    valid = view.valid | on.reshape(H, W)
    return replace(view, screen_points=out, valid=valid)


__all__ = [
    "with_direct_views",
    "ImplicitShape",
    "sphere",
    "ellipsoid",
    "blob",
    "dented",
    "lens",
    "SHAPES",
    "SyntheticRig",
    "SyntheticView",
    "trace_view",
    "view_correspondences",
]


def view_correspondences(
    view: SyntheticView,
    rig: SyntheticRig,
    noise_px: float = 0.0,
    generator: torch.Generator | None = None,
    **kwargs,
):
    """:class:`~torchrecon.surface.correspondences.RayCorrespondences` of a synthetic view,
    built from its two screen-point maps exactly as from measured data, with optional Gaussian
    noise of ``noise_px`` monitor pixels (standard deviation per coordinate) on every screen
    point (seeded by ``generator``)."""
    from torchrecon.surface.correspondences import RayCorrespondences

    sps = []
    for sp in view.screen_points:
        if noise_px > 0:
            n = torch.randn(sp.shape, generator=generator, dtype=sp.dtype).to(sp.device)
            sp = sp + noise_px * n
        sps.append(sp)
    axis = rig.turntable.to(dtype=view.front_point.dtype)
    return RayCorrespondences.from_screen_points(
        sps[0],
        sps[1],
        view.camera,
        rig,
        view.monitor_poses[0],
        view.monitor_poses[1],
        valid=view.valid,
        object_mask=view.object_mask,
        turntable_angle=view.angle,
        axis_point=axis.point,
        axis_dir=axis.dir,
        **kwargs,
    )
