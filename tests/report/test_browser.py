"""The report in a real browser: headless Chromium (Debian's ``chromium``) loads it from the
file system; every image loads, the 3D viewers draw, the console has no errors."""

from __future__ import annotations

import math
import re

import pytest
import torch

from torchrecon.report import Report, grid_mesh
from torchrecon.report.browser import check_report, find_chromium

pytestmark = pytest.mark.skipif(
    find_chromium() is None,
    reason="no chromium on PATH (apt-get install chromium; .ci/run installs it)",
)


def _write(tmp_path):
    rep = Report("browser test")
    sec = rep.section("s")
    sec.image("pic", torch.rand(16, 16, 3))
    sec.plot("plot", {"x": ([0, 1], [1.0, 2.0])}, "x", "y")
    th = torch.linspace(0, 2 * math.pi, 400)
    sec.points("pts", torch.stack([th.cos(), th.sin(), th.sin() * th.cos()], -1))
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, 20), torch.linspace(-1, 1, 20), indexing="ij")
    v, f = grid_mesh(torch.stack([xx, yy, 1 - xx**2 - yy**2], -1), torch.ones(20, 20, dtype=bool))
    sec.mesh("mesh", v, f)
    return rep.write(tmp_path / "report.html", {"a": 1})


def test_report_loads_draws_and_logs_no_error(tmp_path):
    path = _write(tmp_path)
    shot = tmp_path / "shot.png"
    page = check_report(path, screenshot=shot)
    n_img = len(re.findall(r"<img ", path.read_text()))
    assert page.images == n_img and page.images_loaded == n_img, page
    assert page.errors == 0, page.error_text
    assert len(page.drawn) == 2 and min(page.drawn) > 0.005, page.drawn
    assert not [c for c in page.console if "Uncaught" in c or "Failed to load" in c], page.console
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[0] > 100
    # the viewer's canvas shows on the screenshot: pixels of its background colour around
    # pixels that are not
    bg = (abs(img[..., 0].astype(int) - 0x24) + abs(img[..., 1].astype(int) - 0x1F)
          + abs(img[..., 2].astype(int) - 0x1C)) < 6  # fmt: skip
    assert bg.sum() > 1000


def test_a_missing_asset_is_reported(tmp_path):
    path = _write(tmp_path)
    (tmp_path / "report_assets" / "pic.png").unlink()
    page = check_report(path)
    assert page.images_loaded == page.images - 1
    assert page.errors >= 1
