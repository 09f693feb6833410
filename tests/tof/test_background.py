"""Background and table edges never become detections: the table's far edge, the floor and the
wall beyond it, the outline of a bright box (flying and mixed pixels), marks on the table."""

from __future__ import annotations

import pytest
import torch

from torchrecon.sim.tof import Table, ToFScene, ToFSensorModel, robot_views, tea_box
from torchrecon.tof.pipeline import detect
from torchrecon.tof.table import background_support, fit_table


@pytest.fixture(scope="module")
def box_at_the_edge():
    """A bright box on a mid-grey wood-textured table whose far edge lies inside the view (the
    floor and a wall behind it), a sensor with flying pixels at every depth edge and multipath:
    the table around the box and along the far edge is where false detections came from."""
    table = Table(
        albedo=0.4,
        x_range=(0.2, 1.0),
        floor_albedo=0.3,
        wall_x=1.3,
        wall_albedo=0.7,
        texture=0.2,
        texture_kind="wood",
    )
    sensor = ToFSensorModel(flying_pixels=1.0, multipath=0.05, range_noise=0.006)
    scene = ToFScene(table=table, objects=[tea_box((0.72, 0.03), albedo=0.8)], sensor=sensor)
    T1, T2 = robot_views(target=(0.72, 0.0, 0.0), distance=0.6, height=0.5, lateral=0.2)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=7, supersample=1)
    return {"f1": f1, "f2": f2, "P": P, "g1": g1}


def test_support_leaves_out_the_outline_of_an_object(box_at_the_edge):
    f1, g1 = box_at_the_edge["f1"], box_at_the_edge["g1"]
    t = fit_table(f1)
    sup = background_support(f1, t)
    box = g1.object_id == 0
    # the ring of 1-2 px around the box (its flying and mixed pixels): where the box stands in
    # front of the table behind it, a depth edge, it is no support; the part left is the box's
    # foot, where its face meets the table at the same range (measured: 34 % of the ring left,
    # 80 % with the height test alone)
    k = torch.ones(1, 1, 5, 5)
    near = torch.nn.functional.conv2d(box[None, None].float(), k, padding=2)[0, 0] > 0
    ring = near & ~box
    assert int(ring.sum()) > 50
    assert float(sup[ring].float().mean()) < 0.5
    assert float(sup[box].float().mean()) < 0.1
    # the table away from the box and the edge stays support
    assert float(sup[t.inliers].float().mean()) > 0.8


def test_no_background_detection_next_to_a_box_at_the_table_edge(box_at_the_edge):
    f1, f2, P, g1 = (box_at_the_edge[k] for k in ("f1", "f2", "P", "g1"))
    res = detect(f1, f2, P)
    assert [d for d in res.detections if d.verdict == "transparent"] == []
