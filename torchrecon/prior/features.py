"""What the prior sees of a view pair, and how its answer maps back onto the images.

Everything is normalised so that one network serves any image size, framing and object size:

- per view, a square **box** about the silhouette (its bounding box, 15 % margin) is resampled
  to ``size x size`` (bilinear); the back view's box is mirrored left-right so that both views'
  pixels roughly meet (the object turned by pi about a vertical axis);
- depths are **heights** ``h = (z_c - D) / R``: ``z_c`` the depth of the turntable axis (where
  the ray through the silhouette centroid passes nearest to it), ``R`` the silhouette's largest
  inscribed radius in metres at that depth (:func:`scales`);
- the channels per view (:data:`CHANNELS`): the silhouette, the valid mask, the inflated
  height of the silhouette (the answer-free start of the surface stage), the incident ray's
  bend away from the camera ray (x, y of the direction difference in the camera frame) and
  its lateral offset from the camera ray where it crosses depth ``z_c`` (x, y, over ``R``).
  The back view's x components change sign with the mirroring.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from torchrecon.errors import ShapeError
from torchrecon.surface import RayCorrespondences

CHANNELS = ("silhouette", "valid", "inflate", "bend_x", "bend_y", "offset_x", "offset_y")
FEATURE_VERSION = 1
BEND_SCALE = 10.0  # bends of ~0.1 rad become ~1


def _pivot_depth(view: RayCorrespondences, other: RayCorrespondences) -> torch.Tensor:
    """Camera z of the turntable axis point nearest to the ray through the silhouette centroid
    (the midpoint of the two camera centres when the views carry no axis)."""
    cam = view.camera
    ys, xs = torch.nonzero(view.object_mask, as_tuple=True)
    uv = torch.stack([xs.to(cam.dtype).mean(), ys.to(cam.dtype).mean()])[None, None]
    o, d = cam.rays(uv)
    o, d = o[0, 0], d[0, 0]
    if view.axis_point is not None and view.axis_dir is not None:
        a = view.axis_point.to(o)
        u = F.normalize(view.axis_dir.to(o), dim=0)
        w0 = o - a
        b = (d * u).sum()
        s = (b * (w0 * u).sum() - (w0 * d).sum()) / (1 - b * b).clamp_min(1e-9)
        p = o + s * d
    else:
        p = 0.5 * (cam.centers[0] + other.camera.centers[0])
    T = cam.T_cam_world[0]
    return (T[:3, :3] @ p + T[:3, 3])[2]


def scales(views: list[RayCorrespondences]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``z_c (2,)``, ``R (2,)`` (metres) and the silhouettes' distance transforms ``(2, H, W)``
    (pixels to the silhouette's edge) of a view pair."""
    import cv2

    if len(views) != 2:
        raise ShapeError(f"prior: expected a front and a back view, found {len(views)} views")
    for k, v in enumerate(views):
        if int(v.object_mask.sum()) < 4:
            raise ShapeError(f"prior: view {k}: expected a silhouette, found an empty one")
    zc = torch.stack([_pivot_depth(views[0], views[1]), _pivot_depth(views[1], views[0])])
    dts, R = [], []
    for k, v in enumerate(views):
        m = np.pad(v.object_mask.detach().cpu().numpy().astype(np.uint8), 1)
        dt = cv2.distanceTransform(m, cv2.DIST_L2, 5)[1:-1, 1:-1].astype(np.float64)
        dtt = torch.as_tensor(dt, dtype=v.camera.dtype, device=v.camera.device)
        dts.append(dtt)
        R.append(dtt.max().clamp_min(1.0) * zc[k] / v.camera.K[0, 0, 0])
    return zc, torch.stack(R), torch.stack(dts)


def boxes(views: list[RayCorrespondences], margin: float = 0.15) -> torch.Tensor:
    """``(2, 3)`` per view the box ``(cx, cy, half)`` in pixels: a square about the silhouette."""
    out = []
    for v in views:
        ys, xs = torch.nonzero(v.object_mask, as_tuple=True)
        x0, x1 = xs.min().item(), xs.max().item()
        y0, y1 = ys.min().item(), ys.max().item()
        half = 0.5 * max(x1 - x0 + 1, y1 - y0 + 1) * (1.0 + margin) + 1.0
        out.append([0.5 * (x0 + x1), 0.5 * (y0 + y1), half])
    return torch.tensor(out, dtype=torch.float64)


def _crop_grid(box: torch.Tensor, H: int, W: int, size: int, mirror: bool) -> torch.Tensor:
    """``(1, S, S, 2)`` grid_sample coordinates (align_corners=True) of a box's S x S cells."""
    cx, cy, half = (float(x) for x in box)
    t = (torch.arange(size, dtype=torch.float64) + 0.5) / size * 2 - 1  # cell centres in [-1, 1]
    tx = -t if mirror else t
    xs = cx + half * tx
    ys = cy + half * t
    gx = 2 * xs / max(W - 1, 1) - 1
    gy = 2 * ys / max(H - 1, 1) - 1
    g = torch.stack(torch.meshgrid(gy, gx, indexing="ij")[::-1], -1)
    return g[None]


def _uncrop_grid(box: torch.Tensor, H: int, W: int, mirror: bool) -> torch.Tensor:
    """``(1, H, W, 2)`` grid_sample coordinates (align_corners=False) of the image's pixels in a
    box's S x S map (outside the box: beyond [-1, 1])."""
    cx, cy, half = (float(x) for x in box)
    xs = (torch.arange(W, dtype=torch.float64) - cx) / half
    ys = (torch.arange(H, dtype=torch.float64) - cy) / half
    if mirror:
        xs = -xs
    return torch.stack(torch.meshgrid(ys, xs, indexing="ij")[::-1], -1)[None]


def pair_features(views: list[RayCorrespondences], size: int = 64) -> dict[str, torch.Tensor]:
    """The prior's input of a view pair and what maps its answer back.

    Returns:
        ``{"x": (14, S, S) float32 (7 channels per view, CHANNELS), "zc": (2,), "R": (2,),
        "boxes": (2, 3), "inflate": (2, H, W) heights of the inflated silhouettes}``, float64
        except ``x``.
    """
    zc, R, dts = scales(views)
    bx = boxes(views)
    H, W = views[0].shape
    feats, infl = [], []
    for k, v in enumerate(views):
        cam = v.camera
        dt = dts[k].double()
        Rpx = dt.max().clamp_min(1.0)
        h = torch.sqrt((2 * Rpx * dt - dt * dt).clamp_min(0)) / Rpx  # inflate height / R
        infl.append(h)
        T = cam.T_cam_world[0].double()
        Rot, t = T[:3, :3], T[:3, 3]
        p = v.in_point.double() @ Rot.T + t
        d = v.in_dir.double() @ Rot.T  # light travels from the monitor toward the camera
        o, r = cam.pixel_rays()  # (1, H, W, 3) world rays, into the scene
        r = r.reshape(H, W, 3).double() @ Rot.T
        bend = -d - r  # the reversed incident direction against the camera ray
        s = (zc[k] - p[..., 2]) / torch.where(
            d[..., 2].abs() > 1e-9, d[..., 2], torch.ones_like(p[..., 2])
        )
        q = p + s[..., None] * d
        cross = r[..., :2] * (zc[k] / r[..., 2:3])
        off = (q[..., :2] - cross) / R[k]
        val = v.valid.double()
        ch = torch.stack(
            [v.object_mask.double(), val, h, BEND_SCALE * bend[..., 0] * val,
             BEND_SCALE * bend[..., 1] * val, off[..., 0] * val, off[..., 1] * val]
        )  # fmt: skip
        ch = torch.nan_to_num(ch, 0.0, 0.0, 0.0).clamp(-10, 10)
        mirror = k == 1
        g = _crop_grid(bx[k], H, W, size, mirror)
        c = F.grid_sample(ch[None], g, mode="bilinear", padding_mode="zeros", align_corners=True)[0]
        if mirror:
            c[3] = -c[3]
            c[5] = -c[5]
        feats.append(c)
    return {
        "x": torch.cat(feats).float(),
        "zc": zc.double(),
        "R": R.double(),
        "boxes": bx,
        "inflate": torch.stack(infl),
    }


def heights_to_depths(
    h: torch.Tensor, feats: dict[str, torch.Tensor], views: list[RayCorrespondences]
) -> torch.Tensor:
    """Depth maps ``(2, H, W)`` from the network's heights ``h (2, S, S)`` (differentiable):
    ``D = z_c - R h`` inside each silhouette, ``z_c`` outside (the inflate start's convention).
    """
    H, W = views[0].shape
    out = []
    for k, v in enumerate(views):
        g = _uncrop_grid(feats["boxes"][k], H, W, k == 1).to(h)
        hk = F.grid_sample(h[k][None, None], g, mode="bilinear", padding_mode="border",
                           align_corners=False)[0, 0]  # fmt: skip
        zc, R = feats["zc"][k].to(h), feats["R"][k].to(h)
        out.append(torch.where(v.object_mask, zc - R * hk, zc.expand(H, W)))
    return torch.stack(out)


def depths_to_heights(depth: torch.Tensor, feats: dict[str, torch.Tensor]) -> torch.Tensor:
    """Heights ``(2, H, W)`` of depth maps ``(2, H, W)``: ``(z_c - D) / R`` (the training target)."""
    zc, R = feats["zc"].to(depth), feats["R"].to(depth)
    return (zc[:, None, None] - depth) / R[:, None, None]


__all__ = [
    "CHANNELS",
    "FEATURE_VERSION",
    "pair_features",
    "heights_to_depths",
    "depths_to_heights",
    "scales",
    "boxes",
]
