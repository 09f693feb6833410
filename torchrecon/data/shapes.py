"""Random transparent solids with seeded parameters, as implicit functions for the exact tracer.

Each family returns a :class:`~torchrecon.surface.synthetic.ImplicitShape` (``f < 0`` inside,
a bounding radius and the diameter), drawn from a ``torch.Generator``:

- ``waves``: a star-shaped blob ``r(u) = R (1 + A mean_k sin(w <a_k, u> + phi_k))`` over six
  random directions ``a_k`` and phases (the virtual lab's ``bumpy_blob``, as an implicit
  function);
- ``superquadric``: ``((|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1))^(e1/2) - 1`` with
  random semi-axes and exponents (boxy for ``e < 1``, pinched for ``e > 1``);
- ``harmonic``: ``r(u) = R (1 + sum_k c_k m_k(u))`` over the ten monomials of degree 1 to 3 with
  random coefficients (the family of the surface benchmark's asymmetric ``blob``; kept out of
  training by default so that a benchmark can test on a family the prior never saw).

All are rotated by a random rotation and offset from the turntable axis by up to
``center_jitter``.
"""

from __future__ import annotations

import math

import torch

from torchrecon.data.config import DatasetConfig
from torchrecon.surface.synthetic import ImplicitShape


def _uniform(gen: torch.Generator, lo_hi: tuple[float, float], n: int | None = None):
    lo, hi = lo_hi
    u = torch.rand(() if n is None else (n,), generator=gen, dtype=torch.float64)
    out = lo + (hi - lo) * u
    return float(out) if n is None else out


def _rotation(gen: torch.Generator) -> torch.Tensor:
    """A uniformly random rotation ``(3, 3)`` (QR of a Gaussian matrix, signs fixed)."""
    g = torch.randn(3, 3, generator=gen, dtype=torch.float64)
    q, r = torch.linalg.qr(g)
    q = q * torch.sign(torch.diagonal(r))[None]
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _diameter(rad_fn, n: int = 4096) -> float:
    """Largest axis extent of a star-shaped surface ``r(u)`` (fixed direction sample)."""
    g = torch.randn(n, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    u = torch.nn.functional.normalize(g, dim=-1)
    pts = u * rad_fn(u).unsqueeze(-1)
    return float((pts.max(0).values - pts.min(0).values).max())


def _star(name: str, rad_fn, center: torch.Tensor, R: torch.Tensor, rmax: float) -> ImplicitShape:
    def f(x: torch.Tensor) -> torch.Tensor:
        q = (x - center.to(x)) @ R.to(x)  # shape frame
        n = q.norm(dim=-1)
        u = q / n.clamp_min(1e-12).unsqueeze(-1)
        return n - rad_fn(u)

    return ImplicitShape(name, f, center, rmax * 1.01, _diameter(rad_fn))


def waves(gen: torch.Generator, cfg: DatasetConfig, center: torch.Tensor) -> ImplicitShape:
    radius = _uniform(gen, cfg.radius)
    amp = _uniform(gen, cfg.wave_amplitude)
    freq = _uniform(gen, cfg.wave_frequency)
    a = torch.nn.functional.normalize(torch.randn(6, 3, generator=gen, dtype=torch.float64), dim=-1)
    phi = 2 * math.pi * torch.rand(6, generator=gen, dtype=torch.float64)
    R = _rotation(gen)

    def rad(u: torch.Tensor) -> torch.Tensor:
        mod = torch.sin(freq * (u @ a.T.to(u)) + phi.to(u)).mean(-1)
        return radius * (1.0 + amp * mod)

    return _star("waves", rad, center, R, radius * (1.0 + amp))


def harmonic(gen: torch.Generator, cfg: DatasetConfig, center: torch.Tensor) -> ImplicitShape:
    radius = _uniform(gen, cfg.radius)
    amp = _uniform(gen, cfg.harmonic_amplitude)
    c = torch.randn(10, generator=gen, dtype=torch.float64)
    c = amp * c / c.abs().sum()  # |sum_k c_k m_k| <= amp on the unit sphere
    R = _rotation(gen)

    def rad(u: torch.Tensor) -> torch.Tensor:
        x, y, z = u[..., 0], u[..., 1], u[..., 2]
        m = torch.stack(
            [x, y, z, x * y, y * z, z * x, x**3, y**3, z**3, x * y * z], -1
        )  # (..., 10)
        return radius * (1.0 + (m * c.to(u)).sum(-1))

    return _star("harmonic", rad, center, R, radius * (1.0 + amp))


def superquadric(gen: torch.Generator, cfg: DatasetConfig, center: torch.Tensor) -> ImplicitShape:
    radius = _uniform(gen, cfg.radius)
    axes = radius * _uniform(gen, cfg.sq_aspect, 3)
    axes[int(torch.randint(3, (), generator=gen))] = radius  # one semi-axis is the radius
    e1, e2 = (_uniform(gen, cfg.sq_exponent) for _ in range(2))
    R = _rotation(gen)

    def f(x: torch.Tensor) -> torch.Tensor:
        q = ((x - center.to(x)) @ R.to(x)) / axes.to(x)
        a = q.abs().clamp_min(1e-12)
        xy = (a[..., 0] ** (2 / e2) + a[..., 1] ** (2 / e2)) ** (e2 / e1)
        return (xy + a[..., 2] ** (2 / e1)) ** (e1 / 2) - 1.0

    rmax = float(axes.norm())  # the box corner bounds every exponent <= 2
    # diameter: the largest extent of the surface points along a fixed direction sample
    g = torch.randn(4096, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    u = torch.nn.functional.normalize(g, dim=-1)
    a = u.abs().clamp_min(1e-12)
    # radial distance of the superquadric along u in its own frame (scaled by the axes)
    v = a / axes
    s = ((v[:, 0] ** (2 / e2) + v[:, 1] ** (2 / e2)) ** (e2 / e1) + v[:, 2] ** (2 / e1)) ** (
        -e1 / 2
    )
    pts = u * s[:, None]
    diam = float((pts.max(0).values - pts.min(0).values).max())
    return ImplicitShape("superquadric", f, center, rmax * 1.01, diam)


FAMILY_MAKERS = {"waves": waves, "superquadric": superquadric, "harmonic": harmonic}


def random_shape(gen: torch.Generator, cfg: DatasetConfig) -> tuple[str, ImplicitShape]:
    """A family drawn from ``cfg.families`` and a shape of it, from ``gen`` (float64)."""
    fam = cfg.families[int(torch.randint(len(cfg.families), (), generator=gen))]
    d = torch.randn(3, generator=gen, dtype=torch.float64)
    off = cfg.center_jitter * torch.rand((), generator=gen, dtype=torch.float64)
    center = torch.nn.functional.normalize(d, dim=0) * off
    return fam, FAMILY_MAKERS[fam](gen, cfg, center)


__all__ = ["random_shape", "waves", "superquadric", "harmonic", "FAMILY_MAKERS"]
