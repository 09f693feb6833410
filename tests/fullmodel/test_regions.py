"""The region split of a model's Chamfer distance: seen by the pairs or not, side or cap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchrecon.errors import ShapeError
from torchrecon.eval import mesh_errors
from torchrecon.fullmodel.regions import REGIONS, region_errors, region_labels


def test_region_labels_by_the_seen_points_and_the_normal_to_the_axis():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0]])
    nrm = np.array([[1.0, 0, 0], [1.0, 0, 0], [0.0, 0, -1], [0.6, 0, 0.8]])
    seen = np.array([[0.0, 0.0, 0.001]])
    lab = region_labels(pts, nrm, seen, np.array([0.0, 0.0, 2.0]), radius=0.002)
    assert [REGIONS[k] for k in lab] == ["seen side", "unseen side", "seen cap", "unseen cap"]
    # 0.8 = cos(36.9 deg): a cap at 45 degrees, a side at 30
    assert REGIONS[region_labels(pts, nrm, seen, np.array([0, 0, 1.0]), 0.002, 30.0)[3]] == (
        "unseen side"
    )
    assert set(region_labels(pts, nrm, None, np.array([0, 0, 1.0]), 0.002).tolist()) == {2, 3}


@pytest.mark.parametrize(
    "kw, what",
    [
        ({"axis": np.zeros(3)}, "axis"),
        ({"radius": 0.0}, "radius"),
        ({"cap_deg": 100.0}, "cap_deg"),
        ({"normals": np.zeros((2, 3))}, "normals"),
    ],
)
def test_bad_region_arguments_are_one_clear_line(kw, what):
    args = {
        "points": np.zeros((4, 3)),
        "normals": np.tile([0.0, 0.0, 1.0], (4, 1)),
        "seen_points": None,
        "axis": np.array([0.0, 0.0, 1.0]),
        "radius": 1e-3,
    } | kw
    with pytest.raises(ShapeError) as e:
        region_labels(**args)
    assert what in str(e.value) and "\n" not in str(e.value)


def test_a_uniform_offset_splits_like_the_area_and_the_regions_add_up():
    import trimesh

    r, dr = 0.02, 0.0005
    truth = trimesh.creation.icosphere(subdivisions=5, radius=r)
    model = trimesh.creation.icosphere(subdivisions=5, radius=r + dr)
    # the pairs saw the half x > 0, the turntable axis is z
    seen = np.asarray(truth.vertices)[np.asarray(truth.vertices)[:, 0] > 0]
    rec = region_errors(model, truth, seen, np.array([0.0, 0.0, 1.0]), 1e-3, n_samples=20000)
    # the same figure as mesh_errors (the same samples, exact distances)
    assert rec["chamfer_mm"] == pytest.approx(mesh_errors(model, truth, 20000).chamfer_mm, 1e-9)
    assert rec["chamfer_mm"] == pytest.approx(1e3 * dr, rel=0.02)
    parts = rec["regions"]
    assert sum(p["chamfer_mm"] for p in parts.values()) == pytest.approx(rec["chamfer_mm"])
    assert sum(p["area_share"] for p in parts.values()) == pytest.approx(1.0)
    # both caps: 1 - cos 45 deg of a sphere's area; seen: half of it plus a 1 mm band
    cap = 1 - math.cos(math.radians(45))
    band = 1e-3 / (math.pi * r)  # the share of the area within 1 mm of the great circle x = 0
    caps = parts["seen cap"]["area_share"] + parts["unseen cap"]["area_share"]
    assert caps == pytest.approx(cap, abs=0.01)
    seen_share = parts["seen side"]["area_share"] + parts["seen cap"]["area_share"]
    assert seen_share == pytest.approx(0.5 + band, abs=0.015)
    for p in parts.values():  # a uniform error: each region carries its share of the area
        assert p["chamfer_share"] == pytest.approx(p["area_share"], abs=0.01)
        assert p["truth_to_model_mm"] == pytest.approx(1e3 * dr, rel=0.03)
        assert p["model_to_truth_mm"] == pytest.approx(1e3 * dr, rel=0.03)


def test_an_error_in_one_region_is_carried_by_that_region():
    import trimesh

    r = 0.02
    truth = trimesh.creation.icosphere(subdivisions=5, radius=r)
    v = np.array(truth.vertices)
    top = v[:, 2] > r * math.cos(math.radians(30))  # the top cap moves 1 mm up
    v[top, 2] += 1e-3
    model = trimesh.Trimesh(v, truth.faces, process=False)
    rec = region_errors(model, truth, v[v[:, 2] < 0], np.array([0.0, 0.0, 1.0]), 1e-3)
    assert rec["regions"]["unseen cap"]["chamfer_share"] > 0.97
    assert rec["regions"]["seen side"]["chamfer_mm"] < 1e-3 * rec["chamfer_mm"]
