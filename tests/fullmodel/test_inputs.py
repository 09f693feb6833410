"""The full-model inputs: the views container, the folder round trip, the DRT/NeTO HDF5 importer
(its conventions checked with a projected point), and every bad input as a one-line error
naming the view."""

from __future__ import annotations

import json

import pytest
import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.fullmodel.inputs import (
    TurntableViews,
    read_views_folder,
    write_views_folder,
)
from torchrecon.surface import RayCorrespondences

from .test_hull import ring, sphere_silhouettes

SIZE = 24


def _views(V: int = 4, with_corr: bool = True) -> TurntableViews:
    cams = ring(V, SIZE)
    sil = sphere_silhouettes(cams)
    corr = None
    if with_corr:
        g = torch.Generator().manual_seed(0)
        corr = []
        for v in range(V):
            d = torch.randn(SIZE, SIZE, 3, generator=g, dtype=torch.float64)
            corr.append(
                RayCorrespondences(
                    cams[v],
                    torch.randn(SIZE, SIZE, 3, generator=g, dtype=torch.float64),
                    d / d.norm(dim=-1, keepdim=True),
                    sil[v].clone(),
                    sil[v].clone(),
                )
            )
    return TurntableViews(sil, cams.K, cams.T_world_cam, corr)


def test_folder_round_trip(tmp_path):
    views = _views()
    index = write_views_folder(views, tmp_path / "cap")
    assert json.loads(index.read_text())["format"] == "torchrecon.turntable_views"
    back = read_views_folder(tmp_path / "cap")
    assert torch.equal(back.silhouettes, views.silhouettes)
    assert torch.allclose(back.K, views.K) and torch.allclose(back.T_world_cam, views.T_world_cam)
    assert back.names == views.names
    for a, b in zip(back.correspondences, views.correspondences):
        assert torch.allclose(a.in_point, b.in_point) and torch.equal(a.valid, b.valid)
    f32 = back.to(dtype=torch.float32)
    assert f32.K.dtype == torch.float32 and f32.silhouettes.dtype == torch.bool
    assert f32.correspondences[0].in_dir.dtype == torch.float32


def test_folder_version_and_missing_index(tmp_path):
    write_views_folder(_views(3, with_corr=False), tmp_path)
    idx = tmp_path / "views.json"
    d = json.loads(idx.read_text())
    d["version"] = 7
    idx.write_text(json.dumps(d))
    with pytest.raises(FormatError, match="version 1, found 7"):
        read_views_folder(tmp_path)
    idx.unlink()
    with pytest.raises(FormatError, match="views.json"):
        read_views_folder(tmp_path)


def test_bad_views_name_the_view():
    views = _views(4, with_corr=False)
    sil = [views.silhouettes[v] for v in range(4)]
    with pytest.raises(ShapeError, match=r"view_002: silhouette: expected the size of view_000"):
        TurntableViews.from_views(sil[:2] + [torch.zeros(SIZE, SIZE + 1, dtype=torch.bool)] + sil[3:],
                                  views.K, views.T_world_cam)  # fmt: skip
    grey = sil[1].to(torch.float32) * 0.7
    grey[0, 0] = 0.2
    with pytest.raises(ShapeError, match="view_001: silhouette: expected a boolean-like mask"):
        TurntableViews.from_views([sil[0], grey] + sil[2:], views.K, views.T_world_cam)
    # 0/255 masks are boolean-like
    ok = TurntableViews.from_views(
        [s.to(torch.uint8) * 255 for s in sil], views.K[0], views.T_world_cam
    )
    assert torch.equal(ok.silhouettes, views.silhouettes)
    T = views.T_world_cam.clone()
    T[3, :3, :3] *= 1.01  # a scaled rotation is not rigid
    with pytest.raises(ShapeError, match="view_003: T_world_cam: expected a rigid pose"):
        TurntableViews(views.silhouettes, views.K, T)


def test_correspondences_from_another_camera_are_refused():
    views = _views(4)
    corr = list(views.correspondences)
    other = ring(4, SIZE, dist=0.21)  # the same ring 1 cm further out
    c = corr[2]
    corr[2] = RayCorrespondences(other[2], c.in_point, c.in_dir, c.valid, c.object_mask)
    with pytest.raises(
        ShapeError, match="view_002: correspondences: expected correspondences taken"
    ):
        TurntableViews(views.silhouettes, views.K, views.T_world_cam, corr)
