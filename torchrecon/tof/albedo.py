"""The table's albedo under the camera's own light: a region dark by the falloff, or by a glass.

A ToF camera lights the scene from its own centre. A matte table point at range ``s``, seen
along a ray at cosine ``cos`` to the table's normal, returns the amplitude
``a = k rho cos / s^2`` (``k`` the sensor's scale, ``rho`` the albedo). Divided by the plane's
own ``cos / s^2`` (the table plane fitted in the view gives both for every pixel, whatever the
pixel measured), the amplitude becomes ``k rho``: :func:`table_albedo`.

A glass's shadow is the table seen through the glass's walls: the light crosses at least one
wall on the way out and again on the way back, four surfaces, each transmitting
``T_F = 1 - ((n - 1) / (n + 1))^2`` at normal incidence (0.96 for ``n = 1.5``, 0.95 for 1.58):
at most ``T_F^4`` = 0.85 (0.81) of the table's light comes back, less at oblique incidence, through two
walls or with absorption. A region whose albedo is that of the table around it (the ratio of
:func:`albedo_ratio` near 1) is the table itself, dark in the amplitude image only by the
falloff (the far band of a table under a wall) or by the multipath of a neighbour, which the
flat-field of the segmentation (a local maximum over a disc) does not remove. A dark albedo
(a texture's dark squares) is not told apart this way: its ratio against the table around it is
as low as a shadow's.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from torchrecon.geometry.cameras import PinholeCamera


def table_albedo(
    amplitude: torch.Tensor, K: torch.Tensor, normal: torch.Tensor, offset: torch.Tensor | float
) -> torch.Tensor:
    """The amplitude divided by the table plane's falloff ``cos / s^2``, per pixel.

    Args:
        amplitude: ``(H, W)`` the frame's amplitude.
        K: ``(3, 3)`` the camera's intrinsics.
        normal: ``(3,)`` the table's unit normal (camera frame); ``offset``: ``d`` of the plane
            ``normal . X + d = 0`` (:class:`~torchrecon.tof.table.TablePlane`).

    Returns:
        ``(H, W)`` of the amplitude's dtype and device: ``amplitude * s^2 / cos``, ``s`` the range
        at which the pixel's ray meets the plane and ``cos`` the cosine between ray and normal;
        NaN where the ray does not meet the plane in front of the camera.
    """
    dev, dt = amplitude.device, amplitude.dtype
    H, W = amplitude.shape
    K = K.to(device=dev, dtype=torch.float64)
    eye = torch.eye(4, dtype=torch.float64, device=dev)
    cam = PinholeCamera(K[None], eye[None], W, H)
    d = cam.pixels_to_camera_directions(cam.pixel_grid().reshape(1, H * W, 2))[0]
    d = torch.nn.functional.normalize(d, dim=-1).reshape(H, W, 3)
    n = normal.to(device=dev, dtype=torch.float64)
    nd = (d * n).sum(-1)
    s = -torch.as_tensor(offset, device=dev, dtype=torch.float64) / nd
    rho = amplitude.to(torch.float64) * s**2 / nd.abs().clamp_min(1e-3)
    rho = torch.where(torch.isfinite(s) & (s > 0), rho, torch.full_like(rho, float("nan")))
    return rho.to(dt)


def _ring(mask: np.ndarray, inner: int, outer: int) -> np.ndarray:
    """The pixels within ``outer`` px of ``mask (H, W)`` and farther than ``inner`` (discs)."""
    m = mask.astype(np.uint8)
    k_in = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * inner + 1,) * 2)
    k_out = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * outer + 1,) * 2)
    return (cv2.dilate(m, k_out) > 0) & ~(cv2.dilate(m, k_in) > 0)


def albedo_ratio(
    albedo: torch.Tensor,
    region: torch.Tensor,
    support: torch.Tensor,
    inner: int = 3,
    outer: int = 15,
    min_ring: int = 10,
) -> float:
    """The median table albedo of a region over that of the table around it.

    Args:
        albedo: ``(H, W)`` :func:`table_albedo`.
        region: ``(H, W)`` bool, the region (its valid pixels).
        support: ``(H, W)`` bool, the pixels that may stand for the table around it (the table's
            own, valid, on no candidate region).
        inner, outer: the ring around the region, in px (beyond ``inner`` px of it, within
            ``outer``).
        min_ring: the fewest ring pixels the ratio is taken on.

    Returns:
        ``median(albedo[region]) / median(albedo[ring & support])``; NaN with an empty region or
        fewer than ``min_ring`` ring pixels.
    """
    ring = torch.from_numpy(_ring(region.detach().cpu().numpy(), inner, outer)).to(region.device)
    a_in = albedo[region]
    a_in = a_in[torch.isfinite(a_in)]
    a_rg = albedo[ring & support]
    a_rg = a_rg[torch.isfinite(a_rg)]
    if a_in.numel() == 0 or a_rg.numel() < min_ring:
        return float("nan")
    return float(a_in.median() / a_rg.median())
