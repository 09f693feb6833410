"""Screen points as input: the file round trip, and the convention check on the pixels that see
the monitor directly (a half-pixel shift and a row/column swap are caught and named)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrecon.errors import FormatError
from torchrecon.surface.screen_points import (
    check_conventions,
    load_screen_points,
    save_screen_points,
)
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, with_direct_views


@pytest.fixture(scope="module")
def view():
    rig = SyntheticRig(width=40, height=40)
    v = with_direct_views(trace_view(SHAPES["sphere"](), rig, 1.5, 0.0), rig)
    cam, mons = rig.camera_world(), rig.monitor_poses_world()  # angle 0: object = world frame
    return rig, v, cam, mons


def _check(view, sp0, sp1):
    rig, v, cam, mons = view
    return check_conventions(sp0, sp1, cam, rig, mons[0], mons[1], v.valid)


def test_exact_screen_points_are_as_given(view):
    rig, v, _, _ = view
    assert int((v.valid & ~v.object_mask).sum()) > 400  # direct views of the monitor
    chk = _check(view, *v.screen_points)
    assert chk.ok and chk.slip == "as given"
    assert chk.distance_given_m < 1e-9


@pytest.mark.parametrize(
    ("shift", "swap", "name"),
    [
        ((0.5, 0.0), False, "rows shifted by -0.5 px"),
        ((0.0, -0.5), False, "columns shifted by +0.5 px"),
        ((0.5, 0.5), False, "rows shifted by -0.5 px and columns shifted by -0.5 px"),
        ((0.0, 0.0), True, "rows and columns swapped"),
    ],
)
def test_slips_are_named(view, shift, swap, name):
    rig, v, _, _ = view
    sh = torch.tensor(shift, dtype=torch.float64)
    sps = [(sp.flip(-1) if swap else sp) + sh for sp in v.screen_points]
    chk = _check(view, *sps)
    assert chk.slip == name and not chk.ok
    pitch = rig.width_m / rig.n_cols
    # a half pixel moves every direct line off the camera centre by about half a pitch (times
    # the extrapolation from the monitor to the camera); the fix brings it back to the centre
    if not swap:
        assert 0.3 * pitch < chk.distance_given_m < 3 * pitch
    else:
        assert chk.distance_given_m > 5e-3
    assert chk.distance_m < 1e-9
    fixed = [chk.apply(sp) for sp in sps]
    assert torch.allclose(fixed[0][v.valid], v.screen_points[0][v.valid], atol=1e-12)


def test_file_round_trip_and_errors(view, tmp_path):
    rig, v, cam, mons = view
    p = save_screen_points(
        tmp_path / "f.npz", *v.screen_points, cam, rig, mons[0], mons[1], v.valid
    )
    corr, chk = load_screen_points(p)
    assert chk.ok and corr.shape == (40, 40)
    # the object's pixels become correspondences, the direct views are masked as such
    assert 0 < corr.n_valid <= int(v.object_mask.sum())
    assert corr.counts["direct"] > 400
    # a half-pixel slip is refused, naming it
    sh = torch.tensor([0.5, 0.0], dtype=torch.float64)
    save_screen_points(
        tmp_path / "s.npz",
        *(sp + sh for sp in v.screen_points),
        cam,
        rig,
        mons[0],
        mons[1],
        v.valid,
    )
    with pytest.raises(FormatError, match=r"fit the convention 'rows shifted by -0.5 px'"):
        load_screen_points(tmp_path / "s.npz")
    assert not load_screen_points(tmp_path / "s.npz", check=False)[1].ok
    # NaN in the calibration, a missing field
    z = dict(np.load(p))
    z["K"] = z["K"].copy()
    z["K"][0, 0] = math.nan
    np.savez(tmp_path / "nan.npz", **z)
    with pytest.raises(FormatError, match="K: expected finite values"):
        load_screen_points(tmp_path / "nan.npz")
    del z["T_world_monitor_far"]
    np.savez(tmp_path / "miss.npz", **z)
    with pytest.raises(FormatError, match="expected the fields T_world_monitor_far"):
        load_screen_points(tmp_path / "miss.npz")


def test_cli_from_screen_points(tmp_path, capsys):
    """``torchrecon surface --screen-points FRONT BACK``: the views of a turned object from its
    screen points, the convention check's verdict printed; a slip refused in one line."""
    from torchrecon.cli import main

    rig = SyntheticRig(width=32, height=32)
    files = []
    for k, a in enumerate((0.0, math.pi)):
        v = with_direct_views(trace_view(SHAPES["sphere"](), rig, 1.5, a), rig)
        ax = rig.turntable
        files.append(
            save_screen_points(
                tmp_path / f"v{k}.npz",
                *v.screen_points,
                rig.camera_world(),
                rig,
                *rig.monitor_poses_world(),
                v.valid,
                T_obj_world=ax.T_obj_world(a),
                turntable_angle=a,
                axis_point=ax.point,
                axis_dir=ax.dir,
            )  # fmt: skip
        )
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("strides: [1]\niters: [3]\nsearch_rounds: 0\nrefine_levels: []\n")
    out = tmp_path / "out"
    args = ["surface", *map(str, files), "--screen-points", "--config", str(cfg), "--quiet"]
    assert main([*args, "--out", str(out), "--denoise", "0"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "screen-point convention 'as given'" in lines[0]
    assert lines[-1].startswith("surface: ior") and "denoise window off" in lines[-1]
    assert (out / "surface.npz").is_file()
    # a swapped file: one line naming the slip, nothing written
    z = dict(np.load(files[1]))
    for k in ("screen_points_near", "screen_points_far"):
        z[k] = z[k][..., ::-1].copy()
    np.savez(tmp_path / "swapped.npz", **z)
    bad = ["surface", str(files[0]), str(tmp_path / "swapped.npz"), "--screen-points", "--quiet"]
    assert main([*bad, "--out", str(tmp_path / "o2")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'rows and columns swapped'" in err[0]
    assert not (tmp_path / "o2" / "surface.npz").exists()
