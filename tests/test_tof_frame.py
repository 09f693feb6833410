"""ToFFrame on-disk format and pose files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.tof_frame import ToFFrame, load_pose, save_pose


def _frame(h=6, w=8):
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(h, w, 3, generator=g) + torch.tensor([0.0, 0.0, 0.5])
    pts[1, 2] = float("nan")
    K = torch.tensor([[250.0, 0, 3.5], [0, 250.0, 2.5], [0, 0, 1]])
    return ToFFrame(torch.rand(h, w, generator=g), pts[..., 2].clone(), pts, K, {"sensor": "test"})


class TestToFFrame:
    def test_round_trip(self, tmp_path):
        f = _frame()
        f.save(tmp_path / "a.npz")
        g = ToFFrame.load(tmp_path / "a.npz")
        assert torch.equal(g.amplitude, f.amplitude)
        assert torch.equal(g.K, f.K)
        assert torch.allclose(g.points, f.points, equal_nan=True)
        assert torch.allclose(g.depth, f.depth, equal_nan=True)
        assert g.meta == {"sensor": "test"}
        assert torch.equal(g.valid, f.valid)
        assert not bool(g.valid[1, 2]) and int(g.valid.sum()) == 6 * 8 - 1

    def test_no_temp_files_left(self, tmp_path):
        _frame().save(tmp_path / "a.npz")
        assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]

    def test_valid_follows_in_place_edits(self):
        f = _frame()
        assert bool(f.valid[0, 0])
        f.depth[0, 0] = float("nan")
        assert not bool(f.valid[0, 0])

    def test_shape_mismatch(self):
        f = _frame()
        with pytest.raises(ShapeError, match="ToFFrame.depth"):
            ToFFrame(f.amplitude, f.depth[:-1], f.points, f.K)

    def test_wrong_format(self, tmp_path):
        p = tmp_path / "b.npz"
        np.savez(
            p,
            header=np.array(json.dumps({"format": "other", "version": 1})),
            amplitude=np.zeros((2, 2)),
            depth=np.zeros((2, 2)),
            points=np.zeros((2, 2, 3)),
            K=np.eye(3),
        )
        with pytest.raises(FormatError, match="expected format 'torchrecon.tof_frame'"):
            ToFFrame.load(p)

    def test_missing_array(self, tmp_path):
        p = tmp_path / "c.npz"
        np.savez(p, header=np.array("{}"))
        with pytest.raises(FormatError, match="expected array 'amplitude'"):
            ToFFrame.load(p)

    def test_not_npz(self, tmp_path):
        p = tmp_path / "d.npz"
        p.write_text("hello")
        with pytest.raises(FormatError, match="expected an .npz file"):
            ToFFrame.load(p)

    def test_missing_file(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="no such file"):
            ToFFrame.load(tmp_path / "none.npz")


class TestPose:
    def test_round_trip(self, tmp_path):
        T = torch.eye(4, dtype=torch.float64)
        T[:3, 3] = torch.tensor([0.1, -0.2, 0.3])
        save_pose(tmp_path / "p.json", T)
        assert torch.equal(load_pose(tmp_path / "p.json"), T)

    def test_text_and_npy(self, tmp_path):
        T = np.eye(4)
        T[0, 3] = 0.25
        np.savetxt(tmp_path / "p.txt", T)
        np.save(tmp_path / "p.npy", T)
        assert float(load_pose(tmp_path / "p.txt")[0, 3]) == 0.25
        assert float(load_pose(tmp_path / "p.npy")[0, 3]) == 0.25

    def test_bad_shape(self, tmp_path):
        (tmp_path / "p.json").write_text(json.dumps({"T_view1_view2": [[1, 0], [0, 1]]}))
        with pytest.raises(FormatError, match="expected a 4x4 matrix, found shape"):
            load_pose(tmp_path / "p.json")
