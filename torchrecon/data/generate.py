"""One randomised sample of the virtual lab: what a two-view capture gives, and its answer.

A sample is a ``dict`` of numpy arrays (the form a shard stores, see :data:`FIELDS`):

======================  ===================  ============================================
key                     shape, dtype         meaning
======================  ===================  ============================================
``screen_points``       (2, 2, H, W, 2) f4   monitor (row, col) per view (front, back) and
                                             monitor position (near, far), noisy; 0 where
                                             not valid
``valid``               (2, H, W) bool       the pixel has a two-refraction correspondence
``object_mask``         (2, H, W) bool       silhouette (the pixel's ray hits the object)
``transmittance``       (2, H, W) f4         ``exp(-absorption * inner path length)``; 1 off
                                             the object
``depth``               (2, H, W) f4         ground truth: camera z of each view's front
                                             surface (view 1's front is the object's back)
``normal``              (2, H, W, 3) f4      ground truth: outward normals there (object
                                             frame)
``ior``                 () f8                refractive index
``absorption``          () f8                absorption coefficient (1/m)
``noise_px``            () f8                screen-point noise (monitor px)
``rig``                 (4,) f8              camera distance, camera elevation (rad),
                                             monitor distance, monitor shift (m)
``family``              () i8                index into :data:`~torchrecon.data.FAMILIES`
``index``               () i8                the sample's index ``i``
======================  ===================  ============================================

The camera, monitor poses and turntable of a sample follow from ``rig`` and the dataset
settings (:func:`sample_rig`); :func:`sample_views` rebuilds the surface stage's
:class:`~torchrecon.surface.RayCorrespondences` from a sample. The object (an implicit
function) is rebuilt by :func:`sample_shape` from ``(config, i)`` (no mesh is stored).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
import torch

from torchrecon.data.config import FAMILIES, DatasetConfig
from torchrecon.data.shapes import random_shape
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.transforms import look_at
from torchrecon.surface import RayCorrespondences
from torchrecon.surface.synthetic import ImplicitShape, SyntheticRig, trace_view

#: the fields of a sample, in shard order
FIELDS = (
    "screen_points", "valid", "object_mask", "transmittance", "depth", "normal", "ior",
    "absorption", "noise_px", "rig", "family", "index",
)  # fmt: skip


def sample_seed(seed: int, index: int) -> int:
    """The generator seed of sample ``index`` of a dataset seeded ``seed`` (a hash, so that
    neighbouring samples and datasets are unrelated)."""
    h = hashlib.blake2b(f"torchrecon.data:{seed}:{index}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") & ((1 << 63) - 1)


@dataclass
class JitteredRig(SyntheticRig):
    """:class:`~torchrecon.surface.synthetic.SyntheticRig` with the camera raised by
    ``elevation`` radians (it still looks at the pivot)."""

    elevation: float = 0.0

    def camera_world(self) -> PinholeCamera:
        p = torch.as_tensor(self.pivot, dtype=self.dtype)
        d, e = self.camera_distance, self.elevation
        eye = p + torch.tensor([0.0, -d * math.cos(e), d * math.sin(e)], dtype=self.dtype)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=self.dtype)
        T = look_at(eye[None], p[None], up[None])
        return PinholeCamera.from_fov(self.width, self.height, self.fov_x, T)


def sample_rig(cfg: DatasetConfig, rig: np.ndarray | torch.Tensor) -> JitteredRig:
    """The rig of a sample from its ``rig`` vector ``(4,)`` and the dataset settings."""
    r = [float(x) for x in np.asarray(rig, dtype=np.float64)]
    return JitteredRig(
        width=cfg.size, height=cfg.size, fov_x=cfg.fov_x, camera_distance=r[0],
        monitor_distance=r[2], monitor_shift=r[3], n_rows=cfg.monitor_pixels,
        n_cols=cfg.monitor_pixels, width_m=cfg.monitor_size_m, height_m=cfg.monitor_size_m,
        elevation=r[1],
    )  # fmt: skip


def _draw(cfg: DatasetConfig, index: int) -> tuple[torch.Generator, dict]:
    gen = torch.Generator().manual_seed(sample_seed(cfg.seed, index))

    def u(lo_hi) -> float:
        lo, hi = lo_hi
        return float(lo + (hi - lo) * torch.rand((), generator=gen, dtype=torch.float64))

    family, shape = random_shape(gen, cfg)
    p = {
        "family": family,
        "shape": shape,
        "ior": u(cfg.ior),
        "absorption": u(cfg.absorption),
        "noise_px": u(cfg.noise_px),
        "rig": np.array(
            [
                u(cfg.camera_distance),
                math.radians(u(cfg.camera_elevation_deg)),
                u(cfg.monitor_distance),
                u(cfg.monitor_shift),
            ]
        ),
    }
    return gen, p


def sample_shape(cfg: DatasetConfig, index: int) -> ImplicitShape:
    """The object of sample ``index`` (object frame), rebuilt from the settings."""
    return _draw(cfg, index)[1]["shape"]


def make_sample(cfg: DatasetConfig, index: int) -> dict[str, np.ndarray]:
    """Sample ``index`` of the dataset ``cfg``: traced in float64, stored as :data:`FIELDS`.

    Depends only on ``cfg`` (its :meth:`~DatasetConfig.fingerprint`) and ``index``: the same on
    every process, worker and executor.
    """
    gen, p = _draw(cfg, index)
    rig = sample_rig(cfg, p["rig"])
    H = W = cfg.size
    sps = np.zeros((2, 2, H, W, 2), np.float32)
    out = {k: np.zeros((2, H, W), np.float32) for k in ("transmittance", "depth")}
    valid = np.zeros((2, H, W), bool)
    mask = np.zeros((2, H, W), bool)
    normal = np.zeros((2, H, W, 3), np.float32)
    for v, angle in enumerate((0.0, math.pi)):
        tv = trace_view(p["shape"], rig, p["ior"], angle, n_march=cfg.n_march)
        for k, sp in enumerate(tv.screen_points):
            noise = torch.randn(sp.shape, generator=gen, dtype=torch.float64)
            sp = torch.where(tv.valid[..., None], sp + p["noise_px"] * noise, torch.zeros_like(sp))
            sps[v, k] = sp.numpy()
        path = (tv.front_point - tv.back_point).norm(dim=-1)
        trans = torch.where(tv.valid, torch.exp(-p["absorption"] * path), torch.ones_like(path))
        out["transmittance"][v] = trans.numpy()
        out["depth"][v] = tv.depth.numpy()
        normal[v] = tv.front_normal.numpy()
        valid[v] = tv.valid.numpy()
        mask[v] = tv.object_mask.numpy()
    return {
        "screen_points": sps,
        "valid": valid,
        "object_mask": mask,
        "transmittance": out["transmittance"],
        "depth": out["depth"],
        "normal": normal,
        "ior": np.float64(p["ior"]),
        "absorption": np.float64(p["absorption"]),
        "noise_px": np.float64(p["noise_px"]),
        "rig": p["rig"].astype(np.float64),
        "family": np.int64(FAMILIES.index(p["family"])),
        "index": np.int64(index),
    }


def sample_views(
    sample: dict, cfg: DatasetConfig, dtype: torch.dtype = torch.float32
) -> list[RayCorrespondences]:
    """The front and back :class:`~torchrecon.surface.RayCorrespondences` of a sample (arrays or
    tensors, unbatched), as the surface stage builds them from measured screen points."""
    rig = sample_rig(cfg, sample["rig"])
    axis = rig.turntable
    views = []
    for v, angle in enumerate((0.0, math.pi)):
        cam, mons = rig.in_object_frame(angle)
        sp = [torch.as_tensor(np.asarray(sample["screen_points"][v][k])).double() for k in (0, 1)]
        views.append(
            RayCorrespondences.from_screen_points(
                sp[0],
                sp[1],
                cam,
                rig,
                mons[0],
                mons[1],
                valid=torch.as_tensor(np.asarray(sample["valid"][v])),
                object_mask=torch.as_tensor(np.asarray(sample["object_mask"][v])),
                turntable_angle=angle,
                axis_point=axis.point,
                axis_dir=axis.dir,
            ).to(dtype=dtype)  # fmt: skip
        )
    return views


__all__ = [
    "FIELDS",
    "JitteredRig",
    "make_sample",
    "sample_rig",
    "sample_seed",
    "sample_shape",
    "sample_views",
]
