"""The importer of the HDF5 layout of the DRT and NeTO projects: its conventions checked with a
projected point, and bad files as one-line errors naming the view (skipped without h5py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.fullmodel.inputs import read_drt_h5
from torchrecon.geometry.cameras import PinholeCamera

from .test_hull import ring, sphere_silhouettes

SIZE = 24

h5py = pytest.importorskip("h5py")


def _write_drt(path, cams: PinholeCamera, sil: torch.Tensor, flat: bool = True, rays: bool = True):
    """A small file in the DRT layout, in millimetres, written from OpenCV cameras."""
    V, H, W = sil.shape
    T_mm = cams.T_world_cam.clone()
    T_mm[:, :3, 3] *= 1000.0
    proj = torch.linalg.inv(T_mm).numpy()  # world to camera
    o, d = cams.pixel_rays()
    o, d = o[..., 0, :] * 1000.0, d[..., 0, :]
    g = np.random.default_rng(0)
    screen = g.uniform(-200, 200, size=(V, H, W, 3))
    screen[..., 0] = np.where(sil.numpy(), np.abs(screen[..., 0]) + 1.0, 0.0)
    shp = (V, H * W, 3) if flat else (V, H, W, 3)
    with h5py.File(path, "w") as f:
        f["cam_proj"] = proj
        f["cam_k"] = cams.K[0].numpy()
        f["mask"] = sil.numpy().astype(np.uint8) * 255
        f["screen_position"] = screen.reshape(shp)
        if rays:
            f["ray_origin"] = o.numpy().reshape(shp)
            f["ray_dir"] = d.numpy().reshape(shp)
    return screen


@pytest.mark.parametrize("flat", [True, False])
def test_drt_import_conventions(tmp_path, flat):
    cams = ring(5, SIZE)
    sil = sphere_silhouettes(cams)
    screen = _write_drt(tmp_path / "obj.h5", cams, sil, flat=flat, rays=flat)
    views = read_drt_h5(tmp_path / "obj.h5")
    assert torch.allclose(views.T_world_cam, cams.T_world_cam, atol=1e-12)
    assert torch.equal(views.silhouettes, sil)
    # a world point (mm) projected by DRT's convention x ~ K (cam_proj X) lands on the same pixel
    # as the imported camera (OpenCV, metres) puts it
    X_mm = np.array([12.0, -7.0, 9.0])
    with h5py.File(tmp_path / "obj.h5") as f:
        P, K = np.asarray(f["cam_proj"][3]), np.asarray(f["cam_k"])
    x = K @ (P[:3, :3] @ X_mm + P[:3, 3])
    uv_drt = x[:2] / x[2]
    uv, depth = views.cameras[3].project(torch.tensor(X_mm * 1e-3)[None, None])
    assert depth.item() > 0
    np.testing.assert_allclose(uv[0, 0].numpy(), uv_drt, atol=1e-9)
    valid = views.screen_valid
    assert torch.equal(valid, sil)
    np.testing.assert_allclose(views.screen_points[valid].numpy(), screen[sil.numpy()] * 1e-3)


def test_drt_rays_of_another_camera_are_refused(tmp_path):
    cams = ring(4, SIZE)
    sil = sphere_silhouettes(cams)
    _write_drt(tmp_path / "obj.h5", cams, sil)
    with h5py.File(tmp_path / "obj.h5", "r+") as f:
        d = np.asarray(f["ray_dir"])
        a = math.radians(1.0)  # view 1's rays turned by a degree about z
        R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        d[1] = d[1] @ R.T
        f["ray_dir"][...] = d
    with pytest.raises(ShapeError, match="view_001: expected rays of the camera"):
        read_drt_h5(tmp_path / "obj.h5")


def test_drt_bad_files(tmp_path):
    cams = ring(3, SIZE)
    sil = sphere_silhouettes(cams)
    _write_drt(tmp_path / "obj.h5", cams, sil, rays=False)
    with h5py.File(tmp_path / "obj.h5", "r+") as f:
        p = np.asarray(f["cam_proj"])
        p[2, :3, :3] *= 2.0
        f["cam_proj"][...] = p
    with pytest.raises(ShapeError, match="view_002: cam_proj: expected a rigid pose"):
        read_drt_h5(tmp_path / "obj.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(FormatError, match="expected an HDF5 file"):
        read_drt_h5(tmp_path / "junk.h5")
