"""Dense pixel footprints (Scene.trace_footprints, FootprintTrace): exact agreement with the
fixed-sample trace when nothing is refined, convergence with more samples, the criterion."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.sim import load_scene

ROOT = Path(__file__).resolve().parents[2]
SMALL = {
    "rig": {
        "camera": {"width": 40, "height": 30},
        "monitor": {"n_rows": 128, "n_cols": 128},
        "monitor_positions": [0.0],
    },
    "supersample": 2,
}


@pytest.fixture(scope="module")
def scene():
    return load_scene(ROOT / "configs/scenes/sphere_rim.yaml", overrides=SMALL)


@pytest.fixture(scope="module")
def background():
    return torch.rand(128, 128, 3, generator=torch.Generator().manual_seed(0))


def test_unrefined_footprints_equal_the_fixed_sample_trace(scene, background):
    tr = scene.trace()
    fp = scene.trace_footprints(max_supersample=2)
    assert bool((fp.samples == 4).all())
    torch.testing.assert_close(fp.render(background), tr.render(background), atol=2e-7, rtol=0)
    vals = torch.rand(3, 128, 3, generator=torch.Generator().manual_seed(1))
    for axis in ("row", "col"):
        torch.testing.assert_close(
            fp.render_lines(vals, axis), tr.render_lines(vals, axis), atol=2e-7, rtol=0
        )
    torch.testing.assert_close(fp.rho(), tr.rho(), atol=2e-7, rtol=0)
    torch.testing.assert_close(fp.object_mask, tr.object_mask)
    lit = tr.rho() > 0
    torch.testing.assert_close(fp.screen_points()[lit], tr.screen_points()[lit], atol=1e-4, rtol=0)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    torch.testing.assert_close(
        fp.render(background, 0.01, g1), tr.render(background, 0.01, g2), atol=2e-7, rtol=0
    )


def test_refinement_converges(scene, background):
    """The render error against a 32-per-side reference shrinks with every level, and only
    pixels that meet the criterion are refined (the others keep the first pass)."""
    ref = scene.trace_footprints(max_supersample=32).render(background)
    errs = []
    for mx in (2, 4, 8, 16):
        fp = scene.trace_footprints(max_supersample=mx)
        errs.append(float(((fp.render(background) - ref) ** 2).mean().sqrt()))
    assert all(b < 0.7 * a for a, b in zip(errs, errs[1:])), errs
    fp = scene.trace_footprints(max_supersample=16)
    refined = fp.samples > 4
    assert 0 < int(refined.sum()) < 0.2 * refined.numel()
    # the refined pixels are the object's (wide footprints): direct-view pixels keep 4 samples
    assert bool((fp.object_mask[refined] > 0).all())
    # more samples resolve more lines per pixel at the rim
    assert int(fp.footprint_lines("row").max()) > 10


def test_rho_is_kept_by_refinement(scene):
    """Refinement re-integrates the same pixel area: rho of a pixel whose samples all land on
    the monitor changes little (Fresnel varies smoothly across a pixel)."""
    a = scene.trace_footprints(max_supersample=2)
    b = scene.trace_footprints(max_supersample=16)
    both = (a.rho() > 0.5) & (b.rho() > 0.5)
    assert float((a.rho() - b.rho())[both].abs().median()) < 0.01


def test_crop_rows_and_entries(scene, background):
    fp = scene.trace_footprints(max_supersample=8)
    c = fp.crop_rows(5, 25, 3)
    torch.testing.assert_close(c.render(background), fp.render(background)[5:25:3])
    assert int(fp.counts().sum()) == fp.pixel.numel()
    # entries of one pixel-channel are distinct monitor pixels
    pc = fp._entry_pc()
    key = pc * 128 * 128 + fp.pixel
    assert torch.unique(key).numel() == key.numel()


def test_bad_arguments(scene):
    with pytest.raises(ShapeError, match="max_supersample"):
        scene.trace_footprints(supersample=4, max_supersample=2)
    with pytest.raises(ShapeError, match="gap"):
        scene.trace_footprints(gap=0)
    with pytest.raises(ShapeError, match="refine"):
        scene.trace_footprints(refine=1)
