"""Shapes of the virtual lab with batched closest-hit ray intersection.

Every shape has ``intersect(origins (N, 3), dirs (N, 3)) -> (t (N,), normal (N, 3), hit (N,))``:
the distance along the ray (``dirs`` are unit vectors, so ``t`` is in metres) to the closest
surface point with ``t > eps``, the unit **outward** normal there (outward of the solid: a ray
with ``dot(dir, normal) < 0`` is entering the solid), and whether anything was hit. Where
``hit`` is False, ``t`` is ``inf`` and the normal is zero. Shapes store their parameters in
float64 and compute in the dtype/device of the rays.

Shapes:

- :class:`Sphere`, :class:`Ellipsoid` (centre, radii, rotation) -- analytic;
- :class:`Glass` -- a drinking glass: a hollow cylinder with a bottom, analytic;
- :class:`Plane` (infinite) and :class:`Box` -- meant for opaque things (a table, a block);
- :class:`TriangleMesh` -- any watertight triangle mesh (trimesh), from a file or generated
  procedurally (:func:`bumpy_blob`, :func:`torus_knot`). Intersection uses Embree (package
  ``embreex``) when it is installed and otherwise a bounding-volume hierarchy traversed in
  torch (batched over all (ray, node) pairs of a tree level, Moller-Trumbore at the leaves); the hit
  distance and barycentrics are always recomputed in torch in the rays' dtype.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape

try:  # optional accelerator; TORCHRECON_NO_EMBREE=1 forces the torch path
    if os.environ.get("TORCHRECON_NO_EMBREE"):
        raise ImportError("disabled by TORCHRECON_NO_EMBREE")
    from embreex import rtcore_scene as _rtcs
    from embreex.mesh_construction import TriangleMesh as _EmbreeMesh

    HAS_EMBREE = True
except ImportError:  # pragma: no cover - depends on the environment
    HAS_EMBREE = False

DEFAULT_EPS = 1e-6


def _vec(x, n: int = 3, name: str = "vector") -> torch.Tensor:
    t = torch.as_tensor(x, dtype=torch.float64).reshape(-1)
    if t.numel() != n:
        raise ShapeError(f"{name}: expected {n} numbers, found {t.numel()}")
    return t.clone()


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1)


def _check_rays(origins: torch.Tensor, dirs: torch.Tensor) -> None:
    dims = check_shape(origins, "N 3", "origins")
    check_shape(dirs, "N 3", "dirs", dims=dims)


def _closest(
    ts: list[torch.Tensor], normals: list[torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Closest of several candidate hits: ``ts`` (N,) each (inf = none), normals (N, 3) each."""
    T = torch.stack(ts, dim=-1)
    Nm = torch.stack(normals, dim=-2)
    t, k = T.min(dim=-1)
    n = torch.gather(Nm, -2, k[:, None, None].expand(-1, 1, 3)).squeeze(-2)
    hit = torch.isfinite(t)
    n = torch.where(hit[:, None], n, torch.zeros_like(n))
    return t, n, hit


class Shape:
    """Base class: subclasses implement :meth:`intersect`."""

    eps: float = DEFAULT_EPS

    def intersect(
        self, origins: torch.Tensor, dirs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Closest hit with ``t > eps`` of rays ``origins (N, 3)``, unit ``dirs (N, 3)``.

        Returns:
            ``t (N,)`` (inf where no hit), outward unit ``normal (N, 3)`` (0 where no hit) and
            ``hit (N,)`` bool.
        """
        raise NotImplementedError

    def _p(self, x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return x.to(dtype=like.dtype, device=like.device)


def _quadratic_roots(
    a: torch.Tensor, b: torch.Tensor, c: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Roots of ``a t^2 + 2 b t + c = 0`` (a > 0), stable form; returns (t0 <= t1, real)."""
    disc = b * b - a * c
    real = disc >= 0
    s = torch.sqrt(disc.clamp_min(0))
    q = -(b + torch.where(b >= 0, s, -s))  # -(b + sign(b) s), never cancels
    q_safe = torch.where(
        q == 0, torch.full_like(q, 1e-300 if q.dtype == torch.float64 else 1e-30), q
    )
    r0 = q / a
    r1 = c / q_safe
    t0 = torch.minimum(r0, r1)
    t1 = torch.maximum(r0, r1)
    return t0, t1, real


@dataclass
class Sphere(Shape):
    """A sphere of ``radius`` (m) around ``center`` (3,)."""

    center: torch.Tensor
    radius: float
    eps: float = DEFAULT_EPS

    def __post_init__(self) -> None:
        self.center = _vec(self.center, name="Sphere.center")
        self.radius = float(self.radius)
        if not self.radius > 0:
            raise ShapeError(f"Sphere.radius: expected > 0, found {self.radius}")

    def intersect(self, origins, dirs):
        _check_rays(origins, dirs)
        c = self._p(self.center, origins)
        oc = origins - c
        b = _dot(oc, dirs)
        # distance of the chord's midpoint from the centre, computed directly (more accurate
        # than |oc|^2 - b^2 in float32)
        q = oc - b[:, None] * dirs
        disc = self.radius**2 - _dot(q, q)
        real = disc >= 0
        s = torch.sqrt(disc.clamp_min(0))
        t0, t1 = -b - s, -b + s
        inf = torch.full_like(t0, math.inf)
        t = torch.where(t0 > self.eps, t0, torch.where(t1 > self.eps, t1, inf))
        t = torch.where(real, t, inf)
        hit = torch.isfinite(t)
        p = origins + torch.where(hit, t, torch.zeros_like(t))[:, None] * dirs
        n = (p - c) / self.radius
        n = torch.nn.functional.normalize(n, dim=-1)
        n = torch.where(hit[:, None], n, torch.zeros_like(n))
        return t, n, hit


@dataclass
class Ellipsoid(Shape):
    """An ellipsoid ``|diag(1/radii) R^T (p - center)| = 1``.

    Attributes:
        center: (3,) metres.
        radii: (3,) semi-axes along the local x, y, z (metres).
        rotation: (3, 3) local-to-world rotation (columns are the local axes); identity default.
    """

    center: torch.Tensor
    radii: torch.Tensor
    rotation: torch.Tensor | None = None
    eps: float = DEFAULT_EPS

    def __post_init__(self) -> None:
        self.center = _vec(self.center, name="Ellipsoid.center")
        self.radii = _vec(self.radii, name="Ellipsoid.radii")
        if not bool((self.radii > 0).all()):
            raise ShapeError(f"Ellipsoid.radii: expected > 0, found {self.radii.tolist()}")
        R = torch.eye(3, dtype=torch.float64) if self.rotation is None else self.rotation
        self.rotation = torch.as_tensor(R, dtype=torch.float64).reshape(3, 3).clone()

    def intersect(self, origins, dirs):
        _check_rays(origins, dirs)
        c, r, R = (self._p(x, origins) for x in (self.center, self.radii, self.rotation))
        ol = ((origins - c) @ R) / r
        dl = (dirs @ R) / r
        a = _dot(dl, dl)
        b = _dot(ol, dl)
        cc = _dot(ol, ol) - 1.0
        t0, t1, real = _quadratic_roots(a, b, cc)
        inf = torch.full_like(t0, math.inf)
        t = torch.where(t0 > self.eps, t0, torch.where(t1 > self.eps, t1, inf))
        t = torch.where(real, t, inf)
        hit = torch.isfinite(t)
        pl = ol + torch.where(hit, t, torch.zeros_like(t))[:, None] * dl
        n = torch.nn.functional.normalize((pl / r) @ R.T, dim=-1)
        n = torch.where(hit[:, None], n, torch.zeros_like(n))
        return t, n, hit


@dataclass
class Plane(Shape):
    """An infinite plane through ``point`` with unit ``normal`` (the 'outward' side)."""

    point: torch.Tensor
    normal: torch.Tensor
    eps: float = DEFAULT_EPS

    def __post_init__(self) -> None:
        self.point = _vec(self.point, name="Plane.point")
        n = _vec(self.normal, name="Plane.normal")
        if float(n.norm()) < 1e-12:
            raise ShapeError("Plane.normal: expected a non-zero vector, found 0")
        self.normal = n / n.norm()

    def intersect(self, origins, dirs):
        _check_rays(origins, dirs)
        p0, n = self._p(self.point, origins), self._p(self.normal, origins)
        den = dirs @ n
        num = (p0 - origins) @ n
        ok = den.abs() > 1e-12
        t = num / torch.where(ok, den, torch.ones_like(den))
        hit = ok & (t > self.eps)
        t = torch.where(hit, t, torch.full_like(t, math.inf))
        nn = torch.where(hit[:, None], n.expand_as(origins), torch.zeros_like(origins))
        return t, nn, hit


@dataclass
class Box(Shape):
    """An oriented box: ``center`` (3,), ``half_size`` (3,), ``rotation`` (3, 3) local-to-world."""

    center: torch.Tensor
    half_size: torch.Tensor
    rotation: torch.Tensor | None = None
    eps: float = DEFAULT_EPS

    def __post_init__(self) -> None:
        self.center = _vec(self.center, name="Box.center")
        self.half_size = _vec(self.half_size, name="Box.half_size")
        if not bool((self.half_size > 0).all()):
            raise ShapeError(f"Box.half_size: expected > 0, found {self.half_size.tolist()}")
        R = torch.eye(3, dtype=torch.float64) if self.rotation is None else self.rotation
        self.rotation = torch.as_tensor(R, dtype=torch.float64).reshape(3, 3).clone()

    def intersect(self, origins, dirs):
        _check_rays(origins, dirs)
        c, h, R = (self._p(x, origins) for x in (self.center, self.half_size, self.rotation))
        ol = (origins - c) @ R
        dl = dirs @ R
        tiny = 1e-30 if dl.dtype != torch.float64 else 1e-300
        dl_safe = torch.where(dl.abs() < tiny, torch.full_like(dl, tiny), dl)
        ta = (-h - ol) / dl_safe
        tb = (h - ol) / dl_safe
        tmin = torch.minimum(ta, tb)
        tmax = torch.maximum(ta, tb)
        t_near, ax_near = tmin.max(dim=-1)
        t_far, ax_far = tmax.min(dim=-1)
        real = t_near <= t_far
        use_near = t_near > self.eps
        t = torch.where(use_near, t_near, t_far)
        ax = torch.where(use_near, ax_near, ax_far)
        hit = real & (t > self.eps)
        t = torch.where(hit, t, torch.full_like(t, math.inf))
        pl = ol + torch.where(hit, t, torch.zeros_like(t))[:, None] * dl
        sign = torch.sign(torch.gather(pl, 1, ax[:, None])).squeeze(1)
        nl = torch.nn.functional.one_hot(ax, 3).to(ol.dtype) * sign[:, None]
        n = nl @ R.T
        n = torch.where(hit[:, None], n, torch.zeros_like(n))
        return t, n, hit


def _frame_from_axis(axis: torch.Tensor) -> torch.Tensor:
    """A rotation (3, 3) whose third column is the unit ``axis``."""
    z = axis / axis.norm()
    helper = torch.tensor([1.0, 0.0, 0.0], dtype=z.dtype)
    if abs(float(z @ helper)) > 0.9:
        helper = torch.tensor([0.0, 1.0, 0.0], dtype=z.dtype)
    x = torch.linalg.cross(helper, z)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    return torch.stack([x, y, z], dim=-1)


@dataclass
class Glass(Shape):
    """A drinking glass: a hollow cylinder with a bottom, as one closed solid.

    The solid is ``{Ri <= r <= R, 0 <= z <= height} U {r <= R, 0 <= z <= bottom}`` in the local
    frame (z along ``axis``, origin at ``base``, the centre of the outer bottom). Its surfaces:
    outer wall, inner wall, rim (annulus at the top), inner bottom, outer bottom. A ray looking
    through the glass crosses up to four interfaces (two walls on each side).

    Attributes:
        base: (3,) centre of the outer bottom face (m).
        axis: (3,) direction of the glass's axis (bottom to rim).
        radius: outer radius R (m). inner_radius: Ri < R. height: total height (m).
        bottom: thickness of the bottom (m), < height.
    """

    base: torch.Tensor
    axis: torch.Tensor
    radius: float
    inner_radius: float
    height: float
    bottom: float
    eps: float = DEFAULT_EPS

    def __post_init__(self) -> None:
        self.base = _vec(self.base, name="Glass.base")
        self.axis = _vec(self.axis, name="Glass.axis")
        if float(self.axis.norm()) < 1e-12:
            raise ShapeError("Glass.axis: expected a non-zero vector, found 0")
        self.rotation = _frame_from_axis(self.axis)
        if not (0 < self.inner_radius < self.radius):
            raise ShapeError(
                f"Glass: expected 0 < inner_radius < radius, found {self.inner_radius} and {self.radius}"
            )
        if not (0 < self.bottom < self.height):
            raise ShapeError(
                f"Glass: expected 0 < bottom < height, found {self.bottom} and {self.height}"
            )

    def _cyl(self, o, d, radius, z0, z1, outward_sign):
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
        c = o[:, 0] ** 2 + o[:, 1] ** 2 - radius**2
        a_safe = torch.where(a < 1e-24, torch.ones_like(a), a)
        t0, t1, real = _quadratic_roots(a_safe, b, c)
        real = real & (a >= 1e-24)
        inf = torch.full_like(a, math.inf)
        out_t, out_n = [], []
        for t in (t0, t1):
            z = o[:, 2] + t * d[:, 2]
            ok = real & (t > self.eps) & (z >= z0) & (z <= z1)
            tt = torch.where(ok, t, inf)
            p = o + torch.where(ok, t, torch.zeros_like(t))[:, None] * d
            n = torch.stack([p[:, 0], p[:, 1], torch.zeros_like(t)], -1) / radius * outward_sign
            out_t.append(tt)
            out_n.append(n)
        return out_t, out_n

    def _disk(self, o, d, z, r0, r1, nz):
        dz = d[:, 2]
        ok = dz.abs() > 1e-12
        t = (z - o[:, 2]) / torch.where(ok, dz, torch.ones_like(dz))
        p = o + t[:, None] * d
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        ok = ok & (t > self.eps) & (r2 >= r0**2) & (r2 <= r1**2)
        tt = torch.where(ok, t, torch.full_like(t, math.inf))
        n = torch.zeros_like(o)
        n[:, 2] = nz
        return tt, n

    def intersect(self, origins, dirs):
        _check_rays(origins, dirs)
        c, R = self._p(self.base, origins), self._p(self.rotation, origins)
        o = (origins - c) @ R
        d = dirs @ R
        ts, ns = [], []
        t, n = self._cyl(o, d, self.radius, 0.0, self.height, 1.0)
        ts += t
        ns += n
        t, n = self._cyl(o, d, self.inner_radius, self.bottom, self.height, -1.0)
        ts += t
        ns += n
        for z, r0, r1, nz in (
            (self.height, self.inner_radius, self.radius, 1.0),
            (self.bottom, 0.0, self.inner_radius, 1.0),
            (0.0, 0.0, self.radius, -1.0),
        ):
            t, n = self._disk(o, d, z, r0, r1, nz)
            ts.append(t)
            ns.append(n)
        t, n, hit = _closest(ts, ns)
        return t, n @ R.T, hit


@dataclass
class TriangleMesh(Shape):
    """A closed triangle mesh with outward winding.

    Attributes:
        vertices: (V, 3) metres.
        faces: (F, 3) vertex indices, counter-clockwise seen from outside.
        smooth: return interpolated vertex normals (Phong normals) instead of face normals;
            where the two disagree on which side the ray comes from, the face normal is used.
        backend: ``"auto"`` (Embree if installed, else torch), ``"embree"`` or ``"torch"``.
    """

    vertices: torch.Tensor
    faces: torch.Tensor
    smooth: bool = True
    backend: str = "auto"
    eps: float = DEFAULT_EPS
    _embree: object = field(default=None, init=False, repr=False)
    _bvh: object = field(default=None, init=False, repr=False)
    # mesh arrays cast to the rays' (dtype, device), made once instead of on every intersect
    _cast: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.vertices = torch.as_tensor(self.vertices, dtype=torch.float64)
        self.faces = torch.as_tensor(self.faces, dtype=torch.long)
        check_shape(self.vertices, "V 3", "TriangleMesh.vertices")
        check_shape(self.faces, "F 3", "TriangleMesh.faces")
        if self.faces.numel() and (
            int(self.faces.min()) < 0 or int(self.faces.max()) >= self.vertices.shape[0]
        ):
            raise ShapeError(
                f"TriangleMesh.faces: expected indices in [0, {self.vertices.shape[0]}), "
                f"found [{int(self.faces.min())}, {int(self.faces.max())}]"
            )
        if self.backend not in ("auto", "embree", "torch"):
            raise ShapeError(
                f"TriangleMesh.backend: expected auto, embree or torch, found {self.backend!r}"
            )
        if self.backend == "embree" and not HAS_EMBREE:
            raise ShapeError(
                "TriangleMesh.backend: 'embree' requested but embreex is not installed"
            )
        import trimesh

        tm = trimesh.Trimesh(self.vertices.numpy(), self.faces.numpy(), process=False)
        self.vertex_normals = torch.as_tensor(np.array(tm.vertex_normals), dtype=torch.float64)
        v = self.vertices
        self.tri = v[self.faces]  # (F, 3, 3)
        self.lo = v.min(0).values
        self.hi = v.max(0).values

    @classmethod
    def from_trimesh(cls, mesh, **kwargs) -> TriangleMesh:
        """From a ``trimesh.Trimesh`` (its winding is made consistent and outward)."""
        import trimesh

        mesh = mesh.copy()
        trimesh.repair.fix_normals(mesh)
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), **kwargs)

    @classmethod
    def from_file(
        cls, path, scale: float = 1.0, translate=(0.0, 0.0, 0.0), **kwargs
    ) -> TriangleMesh:
        """Load any mesh trimesh reads (OBJ, PLY, STL, ...), scaled then translated (m)."""
        import trimesh

        from torchrecon.errors import FormatError

        try:
            mesh = trimesh.load(str(path), force="mesh")
        except Exception as exc:  # trimesh raises many kinds
            raise FormatError(f"{path}: could not load a triangle mesh ({exc})") from exc
        mesh.apply_scale(scale)
        mesh.apply_translation(np.asarray(translate, dtype=float))
        return cls.from_trimesh(mesh, **kwargs)

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices.numpy(), self.faces.numpy(), process=False)

    # ---------------------------------------------------------------- candidate search
    def _embree_faces(self, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        if self._embree is None:
            scene = _rtcs.EmbreeScene()
            _EmbreeMesh(scene, self.tri.numpy().astype(np.float32))
            self._embree = scene
        # start a little ahead so the surface just left is not found again
        o = (origins + self.eps * dirs).detach().cpu().numpy().astype(np.float32)
        d = dirs.detach().cpu().numpy().astype(np.float32)
        prim = self._embree.run(o, d)
        return torch.as_tensor(np.asarray(prim, dtype=np.int64), device=origins.device)

    def _as(self, name: str, like: torch.Tensor) -> torch.Tensor:
        """``self.<name>`` in the dtype (floats only) and on the device of ``like``, cached."""
        key = (name, like.dtype, like.device)
        if key not in self._cast:
            x = getattr(self, name)
            self._cast[key] = self._p(x, like) if x.is_floating_point() else x.to(like.device)
        return self._cast[key]

    def _torch_faces(self, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """Closest face per ray through a bounding-volume hierarchy traversed in torch."""
        if self._bvh is None:
            self._bvh = _BVH(self.tri.numpy())
        tri = self._as("tri", origins)
        out = torch.full((origins.shape[0],), -1, dtype=torch.long, device=origins.device)
        chunk = 16384
        for r0 in range(0, origins.shape[0], chunk):
            sl = slice(r0, r0 + chunk)
            out[sl] = self._bvh.closest(origins[sl], dirs[sl], tri, self.eps)
        return out

    def intersect(self, origins, dirs):
        _check_rays(origins, dirs)
        N = origins.shape[0]
        use_embree = self.backend == "embree" or (self.backend == "auto" and HAS_EMBREE)
        if N == 0:
            f = torch.zeros(0, dtype=torch.long, device=origins.device)
        elif use_embree:
            f = self._embree_faces(origins, dirs)
        else:
            f = self._torch_faces(origins, dirs)
        hit = f >= 0
        fi = f.clamp_min(0)
        tri = self._as("tri", origins)[fi]
        t, u, v, ok = _moller_trumbore(origins, dirs, tri, self.eps, bary_tol=1e-4)
        hit = hit & ok
        t = torch.where(hit, t, torch.full_like(t, math.inf))
        e1 = tri[:, 1] - tri[:, 0]
        e2 = tri[:, 2] - tri[:, 0]
        ng = torch.nn.functional.normalize(torch.linalg.cross(e1, e2), dim=-1)
        n = ng
        if self.smooth:
            vn = self._as("vertex_normals", origins)[self._as("faces", origins)[fi]]
            w0 = (1 - u - v)[:, None]
            ns = torch.nn.functional.normalize(
                w0 * vn[:, 0] + u[:, None] * vn[:, 1] + v[:, None] * vn[:, 2], dim=-1
            )
            same_side = torch.sign(_dot(ns, dirs)) == torch.sign(_dot(ng, dirs))
            n = torch.where(same_side[:, None], ns, ng)
        n = torch.where(hit[:, None], n, torch.zeros_like(n))
        return t, n, hit


class _BVH:
    """A bounding-volume hierarchy over triangles (median splits, built once with numpy) with
    a batched wavefront traversal in torch: every (ray, node) pair of one tree level is tested
    at once, leaves hold at most ``leaf_size`` triangles."""

    def __init__(self, tri: np.ndarray, leaf_size: int = 8) -> None:
        cen = tri.mean(axis=1)
        lo_t, hi_t = tri.min(axis=1), tri.max(axis=1)
        order = np.arange(tri.shape[0])
        lo, hi, left, right, leaves = [], [], [], [], []
        stack = [(0, tri.shape[0], -1, 0)]  # (start, end, parent, is_right)
        while stack:
            a, b, parent, is_right = stack.pop()
            idx = order[a:b]
            node = len(lo)
            lo.append(lo_t[idx].min(axis=0))
            hi.append(hi_t[idx].max(axis=0))
            left.append(-1)
            right.append(-1)
            leaves.append(None)
            if parent >= 0:
                (right if is_right else left)[parent] = node
            if b - a <= leaf_size:
                leaves[node] = idx.copy()
                continue
            c = cen[idx]
            axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
            srt = idx[np.argsort(c[:, axis], kind="stable")]
            order[a:b] = srt
            m = (a + b) // 2
            stack.append((m, b, node, 1))
            stack.append((a, m, node, 0))
        self.lo = torch.as_tensor(np.array(lo))
        self.hi = torch.as_tensor(np.array(hi))
        self.left = torch.as_tensor(np.array(left), dtype=torch.long)
        self.right = torch.as_tensor(np.array(right), dtype=torch.long)
        lf = np.full((len(lo), leaf_size), -1, dtype=np.int64)
        for i, f in enumerate(leaves):
            if f is not None:
                lf[i, : len(f)] = f
        self.leaf_faces = torch.as_tensor(lf)
        self.is_leaf = self.left < 0
        self._on: dict = {}  # (device, dtype) -> the arrays above there, made on first use

    def closest(
        self, o: torch.Tensor, d: torch.Tensor, tri: torch.Tensor, eps: float
    ) -> torch.Tensor:
        dev, dt = o.device, o.dtype
        key = (dev, dt)
        if key not in self._on:
            self._on[key] = (
                self.lo.to(device=dev, dtype=dt),
                self.hi.to(device=dev, dtype=dt),
                self.left.to(dev),
                self.right.to(dev),
                self.is_leaf.to(dev),
                self.leaf_faces.to(dev),
            )
        lo, hi, left, right, is_leaf, leaf_faces = self._on[key]
        N = o.shape[0]
        tiny = 1e-30 if dt != torch.float64 else 1e-300
        inv = 1.0 / torch.where(d.abs() < tiny, torch.full_like(d, tiny), d)
        best_t = torch.full((N,), math.inf, dtype=dt, device=dev)
        best_f = torch.full((N,), -1, dtype=torch.long, device=dev)
        ray = torch.arange(N, device=dev)
        node = torch.zeros(N, dtype=torch.long, device=dev)
        pad = 1e-9 if dt == torch.float64 else 1e-6
        while ray.numel():
            oo, ii = o[ray], inv[ray]
            ta = (lo[node] - pad - oo) * ii
            tb = (hi[node] + pad - oo) * ii
            tnear = torch.minimum(ta, tb).amax(-1)
            tfar = torch.maximum(ta, tb).amin(-1)
            keep = (tnear <= tfar) & (tfar > eps) & (tnear < best_t[ray])
            ray, node = ray[keep], node[keep]
            leaf = is_leaf[node]
            lr, ln = ray[leaf], node[leaf]
            if lr.numel():
                faces = leaf_faces[ln]  # (P, L)
                t, _, _, ok = _moller_trumbore(
                    o[lr][:, None], d[lr][:, None], tri[faces.clamp_min(0)], eps
                )
                t = torch.where(ok & (faces >= 0), t, torch.full_like(t, math.inf))
                tm, k = t.min(dim=1)
                fm = torch.gather(faces, 1, k[:, None]).squeeze(1)
                best_t = best_t.scatter_reduce(0, lr, tm, reduce="amin")
                win = torch.isfinite(tm) & (tm == best_t[lr])
                best_f[lr[win]] = fm[win]
            ir, inn = ray[~leaf], node[~leaf]
            ray = torch.cat([ir, ir])
            node = torch.cat([left[inn], right[inn]])
        return best_f


def _moller_trumbore(o, d, tri, eps, bary_tol: float = 0.0):
    """Ray-triangle distances; broadcasts ``o, d (..., 3)`` with ``tri (..., 3, 3)``."""
    v0, v1, v2 = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    e1, e2 = v1 - v0, v2 - v0
    s = o - v0
    d, e1, e2, s = torch.broadcast_tensors(d, e1, e2, s)
    p = torch.linalg.cross(d, e2, dim=-1)
    det = (e1 * p).sum(-1)
    ok = det.abs() > 1e-20
    inv = 1.0 / torch.where(ok, det, torch.ones_like(det))
    u = (s * p).sum(-1) * inv
    q = torch.linalg.cross(s, e1, dim=-1)
    v = (d * q).sum(-1) * inv
    t = (e2 * q).sum(-1) * inv
    ok = ok & (u >= -bary_tol) & (v >= -bary_tol) & (u + v <= 1 + bary_tol) & (t > eps)
    return t, u, v, ok


# ---------------------------------------------------------------------- procedural meshes
def _place(verts: np.ndarray, center, rotation) -> np.ndarray:
    """Rotate local vertices by the axis-angle ``rotation`` (rad), then move them to ``center``."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(np.asarray(rotation, dtype=float)).as_matrix()
    return verts @ R.T + np.asarray(center, dtype=float)


def bumpy_blob(
    radius: float = 0.05,
    amplitude: float = 0.2,
    frequency: int = 3,
    subdivisions: int = 4,
    seed: int = 0,
    center=(0.0, 0.0, 0.0),
    n_waves: int = 6,
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A non-convex blob: an icosphere whose radius is modulated by random smooth waves.

    ``r(u) = radius * (1 + amplitude * mean_k sin(frequency * <a_k, u> + phi_k))`` for unit
    directions ``u``, with ``a_k`` and ``phi_k`` drawn from ``seed`` (deterministic). With
    ``subdivisions = 4`` it has 5120 faces, with 5, 20480. ``rotation`` (axis-angle, rad) and
    ``center`` place it.
    """
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    u = np.asarray(mesh.vertices)
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n_waves, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    phi = rng.uniform(0, 2 * np.pi, size=n_waves)
    mod = np.sin(frequency * u @ a.T + phi).mean(axis=1)
    r = radius * (1.0 + amplitude * mod)
    verts = _place(u * r[:, None], center, rotation)
    return TriangleMesh.from_trimesh(trimesh.Trimesh(verts, mesh.faces, process=False))


def torus_knot(
    p: int = 2,
    q: int = 3,
    radius: float = 0.04,
    tube: float = 0.012,
    n_u: int = 256,
    n_v: int = 20,
    center=(0.0, 0.0, 0.0),
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A (p, q) torus knot tube, ``2 n_u n_v`` faces (256 x 20 gives 10240).

    The centre curve is ``((2 + cos(q s)) cos(p s), (2 + cos(q s)) sin(p s), -sin(q s)) *
    radius / 3``; the tube has radius ``tube``, built with a parallel-transport-free frame
    (tangent, principal normal from finite differences), which is smooth for these knots.
    The knot is built around the origin, rotated by ``rotation`` (axis-angle, rad), then moved
    to ``center``.
    """
    import trimesh

    s = np.linspace(0, 2 * np.pi, n_u, endpoint=False)

    def curve(s):
        rr = 2 + np.cos(q * s)
        return np.stack([rr * np.cos(p * s), rr * np.sin(p * s), -np.sin(q * s)], -1) * radius / 3

    c = curve(s)
    h = 1e-4
    tan = curve(s + h) - curve(s - h)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    acc = curve(s + h) - 2 * c + curve(s - h)
    nrm = acc - (acc * tan).sum(1, keepdims=True) * tan
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    bin_ = np.cross(tan, nrm)
    v = np.linspace(0, 2 * np.pi, n_v, endpoint=False)
    verts = (
        c[:, None]
        + tube
        * (np.cos(v)[None, :, None] * nrm[:, None] + np.sin(v)[None, :, None] * bin_[:, None])
    ).reshape(-1, 3)
    i = np.arange(n_u)[:, None]
    j = np.arange(n_v)[None, :]
    a = i * n_v + j
    b = ((i + 1) % n_u) * n_v + j
    cc = ((i + 1) % n_u) * n_v + (j + 1) % n_v
    d = i * n_v + (j + 1) % n_v
    faces = np.concatenate(
        [np.stack([a, b, cc], -1).reshape(-1, 3), np.stack([a, cc, d], -1).reshape(-1, 3)]
    )
    verts = _place(verts, center, rotation)
    return TriangleMesh.from_trimesh(trimesh.Trimesh(verts, faces, process=False))


# ------------------------------------------------- procedural solids with real concavities
# Each is the zero level set of a signed distance-like function (negative inside, metres),
# meshed by marching cubes (scikit-image, Lewiner) on a grid of ``pitch`` (m) padded so that the
# surface is closed, then Taubin-smoothed (trimesh; it keeps the volume, and the mesh stays
# watertight since smoothing moves vertices only). The functions only need the right zero level
# set and a gradient of about unit length near it; they are not exact distances everywhere.
# ``seed`` draws a low-frequency wobble of ``wobble`` x the shape's size (and, for the figurine,
# the limbs' poses), so the solids have no exact symmetry that a reconstruction could exploit.


#: the largest marching-cubes grid of a procedural solid (float32: 256 MB)
MAX_SDF_VOXELS = 64_000_000


def _smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth maximum (a rounded intersection of two solids), blending over ``k`` metres."""
    h = np.clip(0.5 - 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h + k * h * (1.0 - h)


def _smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth minimum (a rounded union), blending over ``k`` metres."""
    return -_smax(-a, -b, k)


def _wobble(p: np.ndarray, size: float, amplitude: float, seed: int, n_waves: int = 6):
    """A smooth random field (metres) of ``amplitude * size``: ``mean_k sin(2 <a_k, p> / size +
    phi_k)`` with ``a_k`` unit vectors and phases drawn from ``seed``."""
    if amplitude == 0.0:
        return 0.0
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n_waves, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    phi = rng.uniform(0, 2 * np.pi, size=n_waves)
    return amplitude * size * np.sin(2.0 * (p @ a.T) / size + phi).mean(axis=-1)


def _capsule(p: np.ndarray, a, b, r: float) -> np.ndarray:
    """Distance to the segment ``a``-``b`` minus ``r``: a capsule."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1) - r


def _ellipsoid_sdf(p: np.ndarray, c, radii) -> np.ndarray:
    """A first-order distance to an axis-aligned ellipsoid (exact on the surface's level set)."""
    q = (p - np.asarray(c, dtype=float)) / np.asarray(radii, dtype=float)
    k0 = np.linalg.norm(q, axis=-1)
    k1 = np.linalg.norm(q / np.asarray(radii, dtype=float), axis=-1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def mesh_from_sdf(
    sdf,
    lo,
    hi,
    pitch: float = 1e-3,
    smooth_iterations: int = 10,
    center=(0.0, 0.0, 0.0),
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A watertight, outward-oriented mesh of the solid ``sdf(p (..., 3)) < 0`` (metres).

    Args:
        sdf: numpy function of points ``(..., 3)`` returning ``(...)``, negative inside.
        lo, hi: (3,) a box containing the solid (m); it is padded by two voxels.
        pitch: voxel size of the marching-cubes grid (m).
        smooth_iterations: Taubin smoothing passes (0: none).
        center, rotation: the solid is built about the origin, rotated by ``rotation``
            (axis-angle, rad), then moved to ``center``.

    Raises:
        ShapeError: if the solid reaches the box (it would not be closed) or is empty.
    """
    import trimesh
    from skimage.measure import marching_cubes

    if not (math.isfinite(pitch) and pitch > 0):
        raise ShapeError(f"procedural solid: pitch: expected > 0 m, found {pitch}")
    lo = np.asarray(lo, dtype=float) - 2 * pitch
    hi = np.asarray(hi, dtype=float) + 2 * pitch
    n = np.ceil((hi - lo) / pitch).astype(int) + 1
    if int(np.prod(n)) > MAX_SDF_VOXELS:
        raise ShapeError(
            f"procedural solid: pitch: expected at most {MAX_SDF_VOXELS} grid voxels, found "
            f"{int(np.prod(n))} at pitch {pitch} m (a coarser pitch)"
        )
    axes = [lo[i] + pitch * np.arange(n[i]) for i in range(3)]
    vol = np.empty(tuple(int(k) for k in n), dtype=np.float32)
    for i0 in range(0, n[0], 16):  # slabs of 16 planes: bounded memory
        sl = np.stack(np.meshgrid(axes[0][i0 : i0 + 16], axes[1], axes[2], indexing="ij"), -1)
        vol[i0 : i0 + 16] = sdf(sl)
    border = np.concatenate(
        [vol[[0, -1]].ravel(), vol[:, [0, -1]].ravel(), vol[:, :, [0, -1]].ravel()]
    )
    if not (vol < 0).any():
        raise ShapeError("procedural solid: expected a non-empty solid, found none in its box")
    if (border <= 0).any():
        raise ShapeError(
            "procedural solid: expected the solid inside its box, found it reaching the box"
        )
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(pitch,) * 3, method="lewiner")
    mesh = trimesh.Trimesh(verts + lo, faces, process=True)
    # keep the largest connected piece: a thin feature may leave a speck behind
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        mesh = max(parts, key=lambda m: len(m.faces))
    if smooth_iterations:
        trimesh.smoothing.filter_taubin(mesh, iterations=smooth_iterations)
    if mesh.volume < 0:
        mesh.invert()
    verts = _place(np.asarray(mesh.vertices), center, rotation)
    return TriangleMesh(verts, np.asarray(mesh.faces))


def bowl(
    radius: float = 0.048,
    wall: float = 0.008,
    depth: float = 0.7,
    pitch: float = 1.5e-3,
    seed: int = 0,
    wobble: float = 0.02,
    center=(0.0, 0.0, 0.0),
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A thick-walled bowl open toward +z: a spherical shell of outer ``radius`` and ``wall``
    thickness cut by a plane, with a rounded rim.

    ``depth`` (0..1) is the share of the sphere's diameter below the cut: the cut is at
    ``z = (2 depth - 1) R`` about the sphere's centre (0.5: a hemisphere; 0.7: deeper). The solid
    is centred vertically on the origin (its height is ``2 depth R``) before ``rotation`` and
    ``center`` place it.
    """
    if not (0 < wall < radius and 0.2 <= depth <= 0.95):
        raise ShapeError(
            f"bowl: expected 0 < wall < radius and depth in [0.2, 0.95], found wall {wall}, "
            f"radius {radius}, depth {depth}"
        )
    r_mid = radius - wall / 2  # the shell's middle sphere
    h = (2 * depth - 1) * r_mid  # height of the cut above the sphere's centre
    w = math.sqrt(max(r_mid**2 - h**2, 0.0))
    z0 = (h - (-radius)) / 2 + (-radius)  # the solid's vertical middle

    def sdf(p):
        q = p + np.array([0.0, 0.0, z0])
        qx = np.linalg.norm(q[..., :2], axis=-1)
        qz = q[..., 2]
        # Quilez's cut hollow sphere: the shell below the cut, the rim rounded
        rim = np.hypot(qx - w, qz - h)
        shell = np.abs(np.linalg.norm(q, axis=-1) - r_mid)
        d = np.where(h * qx < w * qz, rim, shell) - wall / 2
        return d + _wobble(p, radius, wobble, seed)

    b = radius * (1 + 2 * wobble) + wall
    return mesh_from_sdf(sdf, (-b, -b, -b), (b, b, b), pitch, 10, center, rotation)


def saddle(
    radius: float = 0.048,
    thickness: float = 0.02,
    curvature: float = 9.0,
    pitch: float = 1.5e-3,
    seed: int = 0,
    wobble: float = 0.02,
    center=(0.0, 0.0, 0.0),
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A saddle-like solid: a slab of ``thickness`` between two hyperbolic paraboloids
    ``z = curvature (x^2 - y^2) +- thickness / 2`` (m, ``curvature`` in 1/m), cut by a vertical
    cylinder of ``radius`` with rounded edges. Its top is concave along y, its bottom along x."""
    if not (thickness > 0 and radius > 0 and curvature >= 0):
        raise ShapeError(
            f"saddle: expected thickness, radius > 0 and curvature >= 0, found {thickness}, "
            f"{radius}, {curvature}"
        )

    def sdf(p):
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        f = z - curvature * (x * x - y * y)
        g = np.sqrt(1 + 4 * curvature**2 * (x * x + y * y))  # |grad f|
        slab = np.abs(f) / g - thickness / 2
        cyl = np.hypot(x, y) - radius
        return _smax(slab, cyl, 0.004) + _wobble(p, radius, wobble, seed)

    zmax = curvature * radius**2 + thickness / 2 + 2 * wobble * radius
    b = radius * (1 + 2 * wobble)
    return mesh_from_sdf(sdf, (-b, -b, -zmax), (b, b, zmax), pitch, 10, center, rotation)


def ring(
    radius: float = 0.034,
    tube: float = 0.014,
    groove: float = 0.004,
    pitch: float = 1.5e-3,
    seed: int = 0,
    wobble: float = 0.02,
    center=(0.0, 0.0, 0.0),
    rotation=(1.5707963267948966, 0.0, 0.0),
) -> TriangleMesh:
    """A torus-like ring (genus 1): the tube of radius ``tube`` around a circle of ``radius``
    (m), with a rounded channel of depth ``groove`` (m, 0: none) running around its outer
    equator (a tyre's tread: a concavity that silhouettes see only where they cut it across).
    Built about the z axis; the default ``rotation`` (90 degrees about x) stands it up, its
    axis along y (horizontal), so that its hole is seen from the side views of a vertical
    turntable."""
    if not 0 < tube < radius or not 0 <= groove < tube / 2:
        raise ShapeError(
            f"ring: expected 0 < tube < radius and 0 <= groove < tube / 2, found tube {tube}, "
            f"radius {radius}, groove {groove}"
        )
    g_r = 0.5 * tube  # the channel's radius: a tube swept around the outer equator

    def sdf(p):
        rho = np.hypot(p[..., 0], p[..., 1])
        d = np.hypot(rho - radius, p[..., 2]) - tube
        if groove > 0:
            channel = np.hypot(rho - (radius + tube + g_r - groove), p[..., 2]) - g_r
            d = _smax(d, -channel, 0.0015)
        return d + _wobble(p, radius, wobble, seed)

    b = (radius + tube) * (1 + 2 * wobble) + 1e-3
    bz = tube * (1 + 2 * wobble) + 2 * wobble * radius + 1e-3
    return mesh_from_sdf(sdf, (-b, -b, -bz), (b, b, bz), pitch, 10, center, rotation)


def figurine(
    height: float = 0.1,
    pitch: float = 1.5e-3,
    seed: int = 0,
    wobble: float = 0.01,
    center=(0.0, 0.0, 0.0),
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A figurine-like solid of about ``height`` (m) along z: an ellipsoidal body, a head, two
    arms and two legs (capsules) blended by a smooth union, and dents pressed into the belly and
    the back (smooth subtractions of ellipsoids). ``seed`` jitters the limbs' directions (up to about 10
    degrees) and draws the wobble. Concavities: the dents, the armpits, the crotch and the neck.
    """
    if not height > 0:
        raise ShapeError(f"figurine: expected height > 0, found {height}")
    s = height / 0.1  # designed at 10 cm
    rng = np.random.default_rng(seed)
    jit = rng.uniform(-0.18, 0.18, size=(4, 2))  # rad: (limb, [elevation, azimuth])

    def limb(start, elev, azim, length):
        d = np.array(
            [math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev)]
        )
        a = np.asarray(start, dtype=float)
        return a, a + length * d

    body_c, body_r = (0.0, 0.0, 0.0), (0.020, 0.018, 0.026)
    arms = [
        limb((0.017, 0.0, 0.014), -0.7 + jit[0, 0], 0.0 + jit[0, 1], 0.026),
        limb((-0.017, 0.0, 0.014), -0.7 + jit[1, 0], math.pi + jit[1, 1], 0.026),
    ]
    legs = [
        limb((0.010, 0.0, -0.020), -1.35 + jit[2, 0], 0.0 + jit[2, 1], 0.024),
        limb((-0.010, 0.0, -0.020), -1.35 + jit[3, 0], math.pi + jit[3, 1], 0.024),
    ]

    def sdf(p):
        q = p / s
        d = _ellipsoid_sdf(q, body_c, body_r)
        d = _smin(d, np.linalg.norm(q - np.array([0.0, 0.0, 0.040]), axis=-1) - 0.013, 0.004)
        for a, b in arms:
            d = _smin(d, _capsule(q, a, b, 0.0055), 0.004)
        for a, b in legs:
            d = _smin(d, _capsule(q, a, b, 0.0075), 0.004)
        # the dents: the body minus two ellipsoids, rounded: a pit 8 mm deep, 26 mm wide and
        # 34 mm tall in the belly, 7 mm deep, 24 x 30 mm in the back; narrower than the body,
        # so no silhouette sees into them
        for c, r in (
            ((0.0, -0.0195, 0.0), (0.013, 0.0095, 0.017)),
            ((0.0, 0.0195, 0.004), (0.012, 0.0085, 0.015)),
        ):
            d = _smax(d, -_ellipsoid_sdf(q, c, r), 0.003)
        return d * s + _wobble(p, height / 2, wobble, seed)

    b = 0.06 * s
    return mesh_from_sdf(sdf, (-b, -b, -b), (b, b, b), pitch, 10, center, rotation)


def superquadric(
    radii=(0.048, 0.04, 0.036),
    exponent: float = 3.0,
    pitch: float = 1.5e-3,
    center=(0.0, 0.0, 0.0),
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A convex superquadric ``|x/a|^e + |y/b|^e + |z/c|^e <= 1`` (``exponent`` >= 1: convex;
    2 is an ellipsoid, larger is boxier), radii ``(a, b, c)`` in metres."""
    r = np.asarray(radii, dtype=float).reshape(-1)
    if r.shape != (3,) or not (r > 0).all() or not exponent >= 1.0:
        raise ShapeError(
            f"superquadric: expected 3 positive radii and exponent >= 1, found {r.tolist()}, {exponent}"
        )
    e = float(exponent)

    def sdf(p):
        q = np.abs(p) / r
        return ((q**e).sum(-1) ** (1.0 / e) - 1.0) * r.min()

    b = float(r.max())
    return mesh_from_sdf(sdf, (-b, -b, -b), (b, b, b), pitch, 0, center, rotation)


def dish(
    radius: float = 0.045,
    height: float = 0.04,
    hollow_radius: float = 0.033,
    hollow_depth: float = 0.016,
    rounding: float = 0.004,
    pitch: float = 1.5e-3,
    seed: int = 0,
    wobble: float = 0.01,
    center=(0.0, 0.0, 0.0),
    rotation=(0.0, 0.0, 0.0),
) -> TriangleMesh:
    """A solid glass dish: a cylinder of ``radius`` and ``height`` (m, axis z, centred on the
    origin, edges rounded by ``rounding``) with a bowl-shaped hollow pressed into its top: a
    spherical cap ``hollow_radius`` wide at the top face and ``hollow_depth`` deep, its rim
    rounded. A concavity no silhouette of a level or slightly raised camera sees; unlike the
    thin-walled :func:`bowl`, a ray that enters through the hollow's surface leaves through the
    bottom or the side: two refractions, the assumption of the two-surface method."""
    if not (
        0 < hollow_radius < radius - rounding
        and 0 < hollow_depth < height - 2 * rounding
        and 0 < rounding < height / 2
    ):
        raise ShapeError(
            f"dish: expected 0 < hollow_radius < radius - rounding, 0 < hollow_depth < height - "
            f"2 rounding and 0 < rounding < height / 2, found radius {radius}, height {height}, "
            f"hollow_radius {hollow_radius}, hollow_depth {hollow_depth}, rounding {rounding}"
        )
    hz = height / 2
    rs = (hollow_radius**2 + hollow_depth**2) / (2 * hollow_depth)  # the cap's sphere
    cs = np.array([0.0, 0.0, hz - hollow_depth + rs])

    def sdf(p):
        rho = np.hypot(p[..., 0], p[..., 1])
        qx = rho - (radius - rounding)
        qz = np.abs(p[..., 2]) - (hz - rounding)
        cyl = (
            np.hypot(np.maximum(qx, 0), np.maximum(qz, 0))
            + np.minimum(np.maximum(qx, qz), 0)
            - rounding
        )
        hollow = np.linalg.norm(p - cs, axis=-1) - rs
        return _smax(cyl, -hollow, rounding) + _wobble(p, radius, wobble, seed)

    b = radius * (1 + 2 * wobble) + 1e-3
    bz = hz + 2 * wobble * radius + 1e-3
    return mesh_from_sdf(sdf, (-b, -b, -bz), (b, b, bz), pitch, 10, center, rotation)


def shape_mesh(shape: Shape, subdivisions: int = 5):
    """The surface of ``shape`` as a ``trimesh.Trimesh`` in its own frame (metres, outward), or
    ``None`` where no mesh is made (planes, boxes and the glass). Spheres and ellipsoids become
    icospheres of ``subdivisions`` (5: 20480 faces, within 1e-4 of the radius)."""
    import trimesh

    if isinstance(shape, TriangleMesh):
        return shape.to_trimesh()
    if isinstance(shape, (Sphere, Ellipsoid)):
        m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
        v = np.asarray(m.vertices)
        if isinstance(shape, Sphere):
            v = v * shape.radius + shape.center.numpy()
        else:
            v = (v * shape.radii.numpy()) @ shape.rotation.numpy().T + shape.center.numpy()
        return trimesh.Trimesh(v, m.faces, process=False)
    return None


__all__ = [
    "HAS_EMBREE",
    "Shape",
    "Sphere",
    "Ellipsoid",
    "Plane",
    "Box",
    "Glass",
    "TriangleMesh",
    "bumpy_blob",
    "torus_knot",
    "mesh_from_sdf",
    "bowl",
    "saddle",
    "ring",
    "figurine",
    "superquadric",
    "dish",
    "shape_mesh",
]
