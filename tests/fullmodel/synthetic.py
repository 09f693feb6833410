"""Small turntable captures of implicit glass shapes with exact correspondences, for the tests,
the benchmark and a quick start (independent of the virtual lab's scenes).

The surface stage's two-refraction tracer (:mod:`torchrecon.surface.synthetic`) traces each view
of an implicit shape on a turntable; the views' silhouettes, cameras and correspondences (object
frame) make a :class:`~torchrecon.fullmodel.TurntableViews`, and the shape's ground-truth mesh is
its zero level set (marching cubes on a fine grid).

Shapes (metres, about 10 cm across):

- ``bowl``: half a spherical shell (radius 5 cm, wall 6 mm) open toward the camera at angle 0:
  concave; the visual hull of a horizontal ring of views fills the hollow;
- ``dent``: a 5 cm sphere with a spherical dent (4 cm radius, 1.5 cm deep) facing the camera at
  angle 0: concave, the hull fills the dent;
- ``sphere``: a 5 cm sphere, the convex control.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.inputs import TurntableViews
from torchrecon.surface.synthetic import (
    ImplicitShape,
    SyntheticRig,
    trace_view,
    view_correspondences,
)


def bowl(radius: float = 0.05, wall: float = 0.006) -> ImplicitShape:
    """Half a spherical shell open toward ``-y`` (the camera at turntable angle 0)."""

    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.maximum((x.norm(dim=-1) - radius).abs() - wall, x[..., 1])

    c = torch.zeros(3, dtype=torch.float64)
    return ImplicitShape("bowl", f, c, radius + wall + 1e-3, 2 * (radius + wall))


def dent(radius: float = 0.05, dent_radius: float = 0.04, depth: float = 0.015) -> ImplicitShape:
    """A sphere with a spherical dent facing ``-y``."""
    cd = torch.tensor([0.0, -(radius + dent_radius - depth), 0.0], dtype=torch.float64)

    def f(x: torch.Tensor) -> torch.Tensor:
        return torch.maximum(x.norm(dim=-1) - radius, dent_radius - (x - cd.to(x)).norm(dim=-1))

    return ImplicitShape("dent", f, torch.zeros(3, dtype=torch.float64), radius * 1.001, 2 * radius)


def sphere(radius: float = 0.05) -> ImplicitShape:
    """A sphere about the origin."""

    def f(x: torch.Tensor) -> torch.Tensor:
        return x.norm(dim=-1) - radius

    return ImplicitShape(
        "sphere", f, torch.zeros(3, dtype=torch.float64), radius * 1.001, 2 * radius
    )


SHAPES = {"bowl": bowl, "dent": dent, "sphere": sphere}
CONCAVE = ("bowl", "dent")


def truth_mesh(shape: ImplicitShape, n: int = 160):
    """The shape's surface as a watertight, outward ``trimesh.Trimesh`` (marching cubes of ``f``
    on an ``n^3`` grid over its bounding sphere's box)."""
    import trimesh
    from skimage.measure import marching_cubes

    r = float(shape.radius) * 1.05
    c = shape.center.to(torch.float64)
    ax = torch.linspace(-r, r, n, dtype=torch.float64)
    g = torch.stack(torch.meshgrid(ax, ax, ax, indexing="ij"), -1) + c
    vol = shape.f(g.reshape(-1, 3)).reshape(n, n, n).numpy()
    step = float(ax[1] - ax[0])
    v, f, _, _ = marching_cubes(vol, 0.0, spacing=(step,) * 3)
    mesh = trimesh.Trimesh(v - r + c.numpy(), f)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


@dataclass
class SyntheticTurntable:
    """A synthetic turntable capture: ``views`` (object frame, correspondences set), the
    ``mesh`` of the ground truth, the ``shape`` and the ``rig``."""

    views: TurntableViews
    mesh: object
    shape: ImplicitShape
    rig: SyntheticRig


def synthetic_turntable(
    shape: str | ImplicitShape = "bowl",
    n_views: int = 24,
    size: int = 64,
    noise_px: float = 0.0,
    seed: int = 0,
    ior: float = 1.5,
) -> SyntheticTurntable:
    """``n_views`` views at equal turntable steps (an even count gives front/back pairs) of
    ``size x size`` pixels, with correspondences of Gaussian noise ``noise_px`` monitor pixels
    (seeded). float64, CPU."""
    if isinstance(shape, str):
        if shape not in SHAPES:
            raise TorchreconError(f"shape: expected one of {', '.join(SHAPES)}, found {shape!r}")
        shape = SHAPES[shape]()
    rig = SyntheticRig(width=size, height=size)
    gen = torch.Generator().manual_seed(int(seed))
    masks, Ks, Ts, corr = [], [], [], []
    for k in range(int(n_views)):
        a = 2 * math.pi * k / n_views
        g = trace_view(shape, rig, ior, a)
        masks.append(g.object_mask)
        Ks.append(g.camera.K[0])
        Ts.append(g.camera.T_world_cam[0])
        corr.append(view_correspondences(g, rig, noise_px=noise_px, generator=gen))
    views = TurntableViews(torch.stack(masks), torch.stack(Ks), torch.stack(Ts), corr)
    return SyntheticTurntable(views, truth_mesh(shape), shape, rig)


__all__ = ["SHAPES", "CONCAVE", "bowl", "dent", "sphere", "truth_mesh", "synthetic_turntable"]
