"""The silhouette mismatch (pixel-centre rays against the masks) and the pipeline's choice of
the silhouette step's scale by it."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.fullmodel.pipeline import FullModelSettings
from torchrecon.fullmodel.silhouette import silhouette_mismatch
from torchrecon.geometry.cameras import PinholeCamera


def _sphere_views(R=0.05, V=6, size=48):
    a = torch.arange(V, dtype=torch.float64) * 2 * math.pi / V
    eye = 0.3 * torch.stack([torch.cos(a), torch.sin(a), 0.1 * torch.ones_like(a)], -1)
    cams = PinholeCamera.looking_at(eye, torch.zeros_like(eye), size, size, math.radians(30.0))
    o, d = cams.pixel_rays()
    o, d = o[..., 0, :], d[..., 0, :]
    b = (o * d).sum(-1)
    sil = b * b - ((o * o).sum(-1) - R * R) > 0  # the pixel-centre ray meets the sphere
    return cams, sil


def test_mismatch_of_a_sphere_grown_and_shrunk():
    import trimesh

    R = 0.05
    cams, sil = _sphere_views(R)
    ico = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v = torch.as_tensor(ico.vertices)
    f = torch.as_tensor(ico.faces)
    # the icosphere's chords lie within 0.04 % of its radius inside the sphere: it explains
    # the masks but for a few pixels whose centre grazes the outline
    n_sil = int(sil.sum())
    same = silhouette_mismatch(v * R, f, sil, cams)
    assert same.shape == (6, 2) and same.dtype == torch.int64
    assert int(same.sum()) < 0.01 * n_sil
    # a pixel is about 0.3 m * tan(15 deg) / 24 = 3.3 mm here: 2 mm more or less flips a
    # ring of the outline's pixels, on one side only
    grown = silhouette_mismatch(v * (R + 2e-3), f, sil, cams)
    shrunk = silhouette_mismatch(v * (R - 2e-3), f, sil, cams)
    assert int(grown[:, 1].sum()) <= int(same[:, 1].sum()) and int(grown[:, 0].sum()) > 200
    assert int(shrunk[:, 0].sum()) <= int(same[:, 0].sum()) and int(shrunk[:, 1].sum()) > 200
    # the count grows with the error
    bigger = silhouette_mismatch(v * (R + 4e-3), f, sil, cams)
    assert int(bigger[:, 0].sum()) > int(grown[:, 0].sum())


def test_mismatch_refuses_cameras_unlike_the_silhouettes():
    cams, sil = _sphere_views()
    v = torch.zeros(3, 3, dtype=torch.float64)
    f = torch.tensor([[0, 1, 2]])
    with pytest.raises(ShapeError, match="cameras"):
        silhouette_mismatch(v, f, sil[:3], cams)


def test_silhouette_scales_are_checked():
    with pytest.raises(TorchreconError, match="silhouette_scales"):
        FullModelSettings(silhouette_scales=[1.5]).check()
    with pytest.raises(TorchreconError, match="silhouette_scales"):
        FullModelSettings(silhouette_scales=[]).check()
    assert FullModelSettings().silhouette_scales == [0.0, 0.25, 0.5, 0.75, 1.0]
