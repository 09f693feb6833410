"""Refraction, reflection, Fresnel transmission and the Snell normal, batched.

Conventions (docs/conventions.md):

- Directions are unit vectors pointing the way the light (or the traced ray) travels.
- ``eta = n_incident / n_transmitted`` is the ratio of refractive indices across the interface
  in the direction of travel (air to glass: ``1 / 1.5``; glass to air: ``1.5``).
- Normals may be given with either orientation; every function orients them against the
  incident direction internally. :func:`snell_normal` returns the normal facing the incident
  side (``dot(n, d_in) < 0``).

Tracing a camera ray backwards through a refractive object follows the same path as the light
(reversibility), so ``refract`` serves both directions; but when you need the *light's* Snell
normal at an exit point from camera data, pass the light's directions (see DESIGN pitfalls).
"""

from __future__ import annotations

import torch

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(dim=-1, keepdim=True)


def _as_tensor(eta, like: torch.Tensor, name: str = "eta") -> torch.Tensor:
    if isinstance(eta, (int, float)) and not eta > 0:
        raise ShapeError(f"{name}: expected a positive ratio of refractive indices, found {eta}")
    eta = torch.as_tensor(eta, dtype=like.dtype, device=like.device)
    return eta.unsqueeze(-1) if eta.dim() > 0 else eta


def _safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """``sqrt(max(x, 0))`` whose gradient stays finite at and below 0.

    At the critical angle ``cos_t = sqrt(1 - sin2_t)`` has an infinite derivative; a plain
    ``sqrt(clamp(x, 0))`` then gives ``0 * inf = NaN`` gradients. Here the gradient is 0 for
    ``x <= tiny`` and at most ``1 / (2 sqrt(tiny))`` above; ``tiny = eps**2`` of the dtype, so
    the value differs from ``sqrt(x)`` by at most ``eps`` (1.2e-7 in float32).
    """
    tiny = torch.finfo(x.dtype).eps ** 2
    pos = x > tiny
    return torch.where(
        pos, torch.sqrt(torch.where(pos, x, torch.ones_like(x))), torch.zeros_like(x)
    )


def face_against(n: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """Flip normals ``(*, 3)`` so that ``dot(n, d) <= 0``."""
    return torch.where(_dot(n, d) > 0, -n, n)


def reflect(d: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """Mirror directions ``d (*, 3)`` about normals ``n (*, 3)`` (either orientation)."""
    check_shape(d, "* 3", "d")
    check_shape(n, "* 3", "n")
    return d - 2.0 * _dot(d, n) * n


def refract(d: torch.Tensor, n: torch.Tensor, eta) -> tuple[torch.Tensor, torch.Tensor]:
    """Refract unit directions ``d (*, 3)`` at surfaces with unit normals ``n (*, 3)``.

    Args:
        d: incident unit directions (the way the light travels).
        n: unit surface normals, either orientation.
        eta: ``n_incident / n_transmitted``, a float or a tensor broadcastable to ``(*)``.

    Returns:
        ``t (*, 3)`` the refracted unit directions and ``tir (*)`` a bool mask of total internal
        reflection, where ``t`` is set to the mirror direction (so it is always finite).
    """
    check_shape(d, "* 3", "d")
    check_shape(n, "* 3", "n")
    eta_t = _as_tensor(eta, d)
    n = face_against(n, d)
    cos_i = -_dot(d, n)
    sin2_t = eta_t**2 * (1.0 - cos_i**2)
    tir = sin2_t > 1.0
    cos_t = _safe_sqrt(1.0 - sin2_t)
    t = eta_t * d + (eta_t * cos_i - cos_t) * n
    t = torch.where(tir, d + 2.0 * cos_i * n, t)
    return t, tir.squeeze(-1)


def fresnel_transmittance(cos_i: torch.Tensor, eta) -> torch.Tensor:
    """Unpolarised Fresnel power transmittance ``T = 1 - (R_s + R_p) / 2``.

    Args:
        cos_i: cosine of the angle of incidence, ``(*)``, in ``[0, 1]``.
        eta: ``n_incident / n_transmitted``, float or tensor broadcastable to ``(*)``.

    Returns:
        ``(*)`` transmittance in ``[0, 1]``; exactly 0 under total internal reflection.
    """
    check_shape(cos_i, "*", "cos_i")
    if isinstance(eta, (int, float)) and not eta > 0:
        raise ShapeError(f"eta: expected a positive ratio of refractive indices, found {eta}")
    eta_t = torch.as_tensor(eta, dtype=cos_i.dtype, device=cos_i.device)
    cos_i = cos_i.clamp(0.0, 1.0)
    sin2_t = eta_t**2 * (1.0 - cos_i**2)
    tir = sin2_t >= 1.0
    cos_t = _safe_sqrt(1.0 - sin2_t)
    # n1 = eta * n2; use n2 = 1 (only ratios matter).
    n1, n2 = eta_t, torch.ones_like(eta_t)
    rs = ((n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t).clamp_min(1e-12)) ** 2
    rp = ((n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i).clamp_min(1e-12)) ** 2
    T = 1.0 - 0.5 * (rs + rp)
    return torch.where(tir, torch.zeros_like(T), T.clamp(0.0, 1.0))


def snell_normal(d_in: torch.Tensor, d_out: torch.Tensor, eta, eps: float = 1e-12) -> torch.Tensor:
    """The unit surface normal that refracts ``d_in`` into ``d_out``.

    From Snell's law in vector form, ``n1 (d_in x n) = n2 (d_out x n)``, the normal is parallel
    to ``eta * d_in - d_out``. It is returned facing the incident side, ``dot(n, d_in) < 0``.

    Args:
        d_in: incident unit directions ``(*, 3)`` (the way the light travels).
        d_out: refracted unit directions ``(*, 3)``.
        eta: ``n_incident / n_transmitted`` (float or tensor broadcastable to ``(*)``).

    Returns:
        Unit normals ``(*, 3)``. Differentiable in ``d_in``, ``d_out`` and ``eta``. Where
        ``eta == 1`` and ``d_in == d_out`` the normal is undefined; the result is then the
        normalised tiny difference and should be masked by the caller.
    """
    check_shape(d_in, "* 3", "d_in")
    check_shape(d_out, "* 3", "d_out")
    eta_t = _as_tensor(eta, d_in)
    m = eta_t * d_in - d_out
    # |m| is regularised by eps (a length): exact to ~(eps/|m|)^2, finite gradient at m = 0
    m = m / torch.sqrt((m * m).sum(-1, keepdim=True) + eps * eps)
    return face_against(m, d_in)


__all__ = ["face_against", "reflect", "refract", "fresnel_transmittance", "snell_normal"]
