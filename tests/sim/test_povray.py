"""Cross-check of the tracer with POV-Ray 3.7 (skipped where povray is not installed).

The monitor encodes its own continuous coordinates in its colour (16-bit, no anti-aliasing);
POV-Ray's decoded monitor (row, col) per pixel is compared with the tracer's centre ray. The
16-bit quantisation alone is n / 65535 / 2 ~ 0.004 monitor pixel for a 512-pixel monitor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.sim import load_scene
from torchrecon.sim.povray import decode_monitor_image, povray_executable, render_povray, write_pov

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"rig": {"camera": {"width": 160, "height": 120}}, "supersample": 1}
needs_povray = pytest.mark.skipif(
    povray_executable() is None, reason="povray (POV-Ray 3.7) is not installed"
)


def _compare(scene, turntable_angle=0.0, object_only=True, dtype=torch.float64, pov=None):
    rc, valid = pov if pov is not None else render_povray(scene, turntable_angle=turntable_angle)
    r = scene.trace(dtype=dtype, turntable_angle=turntable_angle)
    ours = r.monitor_rc[:, :, 0, 0].double()
    on = r.on_monitor[:, :, 0, 0]
    mask = on & valid
    if object_only:
        # the object's pixels whose centre ray crosses two interfaces (no TIR: POV-Ray would
        # follow a totally internally reflected ray, the tracer drops it)
        mask = mask & r.hit & (r.n_interfaces == 2) & ~r.tir
    err = (rc - ours).norm(dim=-1)[mask].numpy()
    return err, mask, on, valid


@needs_povray
class TestPovray:
    def test_bare_monitor_calibration(self):
        """No object: the camera models agree, pixel centres included."""
        sc = load_scene(ROOT / "configs/scenes/sphere.yaml", overrides={**SMALL, "objects": []})
        err, mask, on, valid = _compare(sc, object_only=False)
        assert torch.equal(on, valid)
        assert mask.all()
        assert np.percentile(err, 99) < 0.01

    def test_sphere(self):
        sc = load_scene(ROOT / "configs/scenes/sphere.yaml", overrides=SMALL)
        pov = render_povray(sc)
        for dtype in (torch.float64, torch.float32):
            err, mask, _, _ = _compare(sc, dtype=dtype, pov=pov)
            assert mask.sum() > 3000  # 3212 here
            assert np.mean(err < 0.05) >= 0.99  # the criterion
            assert np.percentile(err, 99) < 0.01  # what it reaches (~0.005, the quantisation)

    def test_ellipsoid_on_turntable(self):
        sc = load_scene(
            ROOT / "configs/scenes/ellipsoid.yaml",
            overrides={
                **SMALL,
                "rig": {
                    **SMALL["rig"],
                    "turntable": {"axis_point": [0.0, 0.0, 0.1], "angles": [0.6]},
                },
            },
        )
        err, mask, _, _ = _compare(sc, turntable_angle=0.6)
        assert mask.sum() > 1500  # 2334 here
        assert np.mean(err < 0.05) >= 0.99
        assert np.percentile(err, 99) < 0.01


class TestWritePov:
    def test_file_content(self, tmp_path):
        sc = load_scene(ROOT / "configs/scenes/sphere.yaml", overrides=SMALL)
        p = tmp_path / "s.pov"
        write_pov(sc, p)
        text = p.read_text()
        assert "#version 3.7;" in text and "assumed_gamma 1.0" in text
        assert "ior 1.5" in text and "emission 1" in text
        assert list(tmp_path.iterdir()) == [p]  # written atomically, no temp file left

    def test_refuses_meshes(self, tmp_path):
        sc = load_scene(ROOT / "configs/scenes/blob.yaml", overrides=SMALL)
        with pytest.raises(ShapeError, match="Sphere or Ellipsoid"):
            write_pov(sc, tmp_path / "b.pov")

    def test_decode(self):
        img = np.zeros((2, 2, 3))
        img[0, 0] = [0.5 / 4, 1.5 / 8, 1.0]
        rc, valid = decode_monitor_image(img, n_rows=8, n_cols=4)
        assert valid.tolist() == [[True, False], [False, False]]
        torch.testing.assert_close(rc[0, 0], torch.tensor([1.0, 0.0], dtype=torch.float64))
