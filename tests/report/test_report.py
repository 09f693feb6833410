"""The HTML report writer: pictures with known answers, the files it writes, all or nothing."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.report import Report, grid_mesh
from torchrecon.report.images import BAD, colormap, flow_field, strip, to_rgb8


def test_colormap_range_and_invalid():
    v = torch.linspace(0, 1, 100).reshape(10, 10)
    valid = torch.ones(10, 10, dtype=torch.bool)
    valid[0, 0] = False
    rgb, lo, hi = colormap(v, valid, vmin=0.0, vmax=1.0, cmap="gray")
    assert (lo, hi) == (0.0, 1.0)
    assert (rgb[0, 0] == BAD).all()
    # grey map: the red channel rises with the value, ends at white
    assert (np.diff(rgb.reshape(-1, 3)[1:, 0].astype(int)) >= 0).all()
    assert tuple(rgb[-1, -1]) == (255, 255, 255)
    # the default range is the 1st-99th percentile of the valid values
    _, lo, hi = colormap(v, valid)
    ref = v.flatten()[1:].numpy()
    assert lo == pytest.approx(np.percentile(ref, 1)) and hi == pytest.approx(
        np.percentile(ref, 99)
    )


def test_flow_of_an_affine_map_is_zero_and_a_shift_has_its_hue():
    H, W = 20, 30
    yy, xx = torch.meshgrid(torch.arange(H.__float__()), torch.arange(float(W)), indexing="ij")
    s = torch.stack([2.0 * xx + 0.5 * yy + 3.0, -yy + 0.1 * xx + 7.0], -1).double()
    ok = torch.ones(H, W, dtype=torch.bool)
    rgb, _ = flow_field(s, ok, max_px=1.0)
    assert rgb.min() >= 254  # no displacement: white everywhere
    # a patch displaced by +2 px in monitor columns: hue 0 (red), full saturation
    s2 = s.clone()
    s2[5:10, 5:10, 0] += 2.0
    direct = ok.clone()
    direct[5:10, 5:10] = False
    rgb, mx = flow_field(s2, ok, direct, max_px=2.0)
    assert mx == 2.0
    patch = rgb[5:10, 5:10].reshape(-1, 3).astype(int)
    assert (patch[:, 0] > 250).all() and (patch[:, 1:] < 5).all()
    assert rgb[15:, 15:].min() >= 254


def test_strip_and_rgb8_shapes():
    a = torch.rand(12, 16, 3)
    b = np.zeros((24, 8), np.float32)
    s = strip([a, b], height=48, gap=2)
    assert s.shape == (48, 64 + 2 + 16, 3) and s.dtype == np.uint8
    with pytest.raises(ShapeError, match="expected"):
        to_rgb8(torch.zeros(2, 3, 5))


def test_grid_mesh_counts():
    H, W = 5, 7
    p = torch.randn(H, W, 3)
    ok = torch.ones(H, W, dtype=torch.bool)
    v, f = grid_mesh(p, ok)
    assert v.shape == (H * W, 3) and f.shape == (2 * (H - 1) * (W - 1), 3)
    ok[2, 3] = False  # one hole removes the four blocks around it
    v, f = grid_mesh(p, ok)
    assert v.shape[0] == H * W - 1 and f.shape[0] == 2 * ((H - 1) * (W - 1) - 4)
    assert f.max() == v.shape[0] - 1


def _report() -> Report:
    rep = Report("test report", "sub")
    sec = rep.section("A", "intro")
    sec.image("pic", torch.rand(8, 10, 3), "a picture")
    sec.table("tab", [{"a": 1, "b": 0.5}, {"a": 2, "c": math.nan}], "a table")
    sec.plot("plot", {"x": ([0, 1, 2], [3.0, 2.0, 1.0])}, "x", "y")
    th = torch.linspace(0, 2 * math.pi, 50)
    sec.points("pts", torch.stack([th.cos(), th.sin(), th * 0.1], -1), torch.rand(50, 3))
    v, f = grid_mesh(torch.randn(4, 4, 3), torch.ones(4, 4, dtype=torch.bool))
    sec.mesh("mesh", v, f)
    rep.section("B").pending("the stage of issue N")
    return rep


def test_write_makes_html_and_assets(tmp_path):
    path = _report().write(tmp_path / "r.html", {"k": 1, "p": tmp_path})
    text = path.read_text()
    assets = tmp_path / "r_assets"
    srcs = re.findall(r'(?:src)="([^"]+)"', text)
    assert srcs and all((tmp_path / s).is_file() for s in srcs), srcs
    assert len(re.findall(r"<img ", text)) == 2
    assert len(re.findall(r'<canvas class="viewer"', text)) == 2
    assert "Not built yet: the stage of issue N" in text
    rows = json.loads((assets / "tab.json").read_text())
    assert rows == [{"a": 1, "b": 0.5}, {"a": 2, "c": None}]
    assert json.loads((assets / "settings.json").read_text())["k"] == 1
    assert torch.__version__ in text
    assert not list(tmp_path.glob(".*tmp*"))


def test_write_replaces_and_a_failure_leaves_the_old_report(tmp_path, monkeypatch):
    rep = _report()
    rep.write(tmp_path / "r.html")
    before = (tmp_path / "r.html").read_text()
    import torchrecon.report.html as h

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(h, "_png", boom)
    with pytest.raises(OSError, match="disk full"):
        rep.write(tmp_path / "r.html")
    assert (tmp_path / "r.html").read_text() == before
    assert (tmp_path / "r_assets" / "pic.png").is_file()
    assert not list(tmp_path.glob(".*tmp*"))


def test_points_and_mesh_are_checked():
    sec = Report("t").section("s")
    with pytest.raises(ShapeError, match="one colour per point"):
        sec.points("p", torch.zeros(5, 3), torch.zeros(4, 3))
    with pytest.raises(ShapeError, match="face index"):
        sec.mesh("m", torch.zeros(3, 3), torch.tensor([[0, 1, 3]]))
