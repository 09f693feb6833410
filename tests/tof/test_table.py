"""The table plane: RANSAC fit, what lies beyond the table, the pose test, bad frames."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from torchrecon.errors import CalibrationError, ShapeError
from torchrecon.geometry.transforms import se3_from_rt, se3_inverse
from torchrecon.sim.tof import (
    FLOOR_ID,
    TABLE_ID,
    WALL_ID,
    Table,
    ToFScene,
    robot_views,
    thermos,
)
from torchrecon.tof.pipeline import detect
from torchrecon.tof.table import NoTableError, TableParams, check_frame, fit_table
from torchrecon.tof_frame import ToFFrame


@pytest.fixture(scope="module")
def edge_pair():
    """A dark table whose far edge lies inside the view, the floor and a wall behind it, no
    object: the scene whose far edge fooled the former detector."""
    table = Table(albedo=0.12, x_range=(0.2, 1.05), floor_albedo=0.3, wall_x=1.35, wall_albedo=0.6)
    scene = ToFScene(table=table, objects=[])
    T1, T2 = robot_views(target=(0.75, 0.0, 0.0), distance=0.62, height=0.5, lateral=0.22)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=4, supersample=1)
    return {"f1": f1, "f2": f2, "P": P, "g1": g1, "T1": T1}


def test_plane_is_the_table_top(edge_pair):
    f1, T1 = edge_pair["f1"], edge_pair["T1"]
    t = fit_table(f1)
    # the table's normal (world +z) and offset (camera height 0.5 m) in the camera frame
    up_cam = se3_inverse(T1.to(torch.float64))[:3, :3] @ torch.tensor(
        [0.0, 0.0, 1.0], dtype=torch.float64
    )
    assert float((t.normal * up_cam).sum()) > 0.9995
    assert abs(float(t.offset) - 0.5) < 0.005
    assert t.inlier_fraction > 0.5


def test_floor_and_wall_are_beyond_the_table(edge_pair):
    f1, g1 = edge_pair["f1"], edge_pair["g1"]
    t = fit_table(f1)
    ids = g1.object_id
    other = ((ids == FLOOR_ID) | (ids == WALL_ID)) & f1.valid
    table = (ids == TABLE_ID) & f1.valid
    assert int(other.sum()) > 500
    assert float(t.beyond[other].float().mean()) > 0.97
    assert float(t.beyond[table].float().mean()) < 0.01


def test_no_detection_beyond_the_table(edge_pair):
    res = detect(edge_pair["f1"], edge_pair["f2"], edge_pair["P"])
    assert res.detections == []
    assert res.segmentation1.info["beyond_table"] >= 0


def test_pose_that_misses_the_table_says_by_how_much(edge_pair):
    # the pose lifted by 6 cm: the table planes are 6 cm apart
    lift = se3_from_rt(
        torch.eye(3, dtype=torch.float64), torch.tensor([0.0, -0.06, 0.0], dtype=torch.float64)
    )
    P = edge_pair["P"].to(torch.float64) @ lift
    with pytest.raises(
        CalibrationError, match=r"found them \d+\.\d deg and [45]\.\d cm apart"
    ) as e:
        detect(edge_pair["f1"], edge_pair["f2"], P)
    assert "\n" not in str(e.value)


def _frame_like(f: ToFFrame, **kw) -> ToFFrame:
    return dataclasses.replace(f, **kw)


def test_all_invalid_frame_is_one_line(edge_pair):
    f1 = edge_pair["f1"]
    nan = torch.full_like(f1.depth, float("nan"))
    bad = _frame_like(f1, depth=nan, points=torch.full_like(f1.points, float("nan")))
    with pytest.raises(
        NoTableError, match=r"view 2: expected at least 20 % valid pixels.*found 0\.0 %"
    ):
        detect(f1, bad, edge_pair["P"])


def test_saturated_frame_is_one_line(edge_pair):
    f1 = edge_pair["f1"]
    bad = _frame_like(f1, amplitude=torch.ones_like(f1.amplitude))
    with pytest.raises(NoTableError, match=r"view 1: 100\.0 % of the pixels are saturated"):
        detect(bad, edge_pair["f2"], edge_pair["P"])


def test_view_without_a_table_is_one_line(edge_pair):
    f1 = edge_pair["f1"]
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(f1.points.shape, generator=g, dtype=torch.float64).to(f1.points.dtype)
    pts[..., 2] += 0.5  # points scattered through a 1 m cube in front of the camera
    bad = _frame_like(f1, points=pts, depth=pts[..., 2].clone())
    with pytest.raises(NoTableError, match=r"view 1: no table plane: the best plane holds"):
        fit_table(bad, TableParams(), "view 1")
    with pytest.raises(NoTableError, match="no table plane"):
        detect(bad, edge_pair["f2"], edge_pair["P"])


def test_frames_from_different_sensors(edge_pair):
    f1, f2 = edge_pair["f1"], edge_pair["f2"]
    K = f2.K.clone()
    K[0, 0] *= 1.05
    with pytest.raises(ShapeError, match="one sensor .* intrinsics"):
        detect(f1, _frame_like(f2, K=K), edge_pair["P"])
    with pytest.raises(ShapeError, match="one sensor"):
        detect(f1, _frame_like(f2, meta={"sensor": "other-cam"}), edge_pair["P"])
    check_frame(f1, "view 1")  # the good frame passes


def test_a_dark_object_standing_on_the_table_is_not_a_shadow():
    """A black thermos is dark like a glass shadow, but its points stand above the table: it is
    called opaque before matching, and says why."""
    scene = ToFScene(table=Table(albedo=0.6), objects=[thermos((0.75, 0.0))])
    T1, T2 = robot_views(target=(0.75, 0.0, 0.0), distance=0.62, height=0.5, lateral=0.22)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=2, supersample=1)
    res = detect(f1, f2, P)
    on_jug = [
        d
        for d in res.detections
        if int((d.region & (g1.object_id == 0)).sum()) > max(50, 0.8 * int(d.region.sum()))
    ]
    assert on_jug and all(d.verdict == "opaque" for d in on_jug)
    # most of it is stopped before matching (the thermos's foot, near the table, is left to
    # the checks)
    early = [d for d in on_jug if d.stage == "segmented" and "above the table" in d.match.reason]
    area = sum(int(d.region.sum()) for d in on_jug)
    assert sum(int(d.region.sum()) for d in early) >= 0.8 * area
