"""A turntable capture folder (capture.json, frames) with its mattes solved per view as an input
of the full-model stage: a tiny simulated capture, matted, read back and run end to end."""

from __future__ import annotations

import math

import pytest
import torch
import yaml

from torchrecon.cli import main
from torchrecon.errors import FormatError
from torchrecon.fullmodel import read_capture_views, visual_hull
from torchrecon.fullmodel.pipeline import auto_grid
from torchrecon.fullmodel.simulated import turntable_scene_path

Q = ["--quiet"]
N_VIEWS = 8


@pytest.fixture(scope="module")
def matted(tmp_path_factory):
    """8 views (45 degrees apart) of the convex scene at 32 x 32, a 256 x 256 monitor, two
    positions, a 24-image plan, one matte per view and position."""
    root = tmp_path_factory.mktemp("capture")
    doc = yaml.safe_load(turntable_scene_path("convex").read_text())
    doc["rig"]["camera"].update(width=32, height=32)
    doc["rig"]["monitor"].update(n_rows=256, n_cols=256)
    doc["rig"]["turntable"]["n_angles"] = N_VIEWS
    scene = root / "scene.yaml"
    scene.write_text(yaml.safe_dump(doc))
    plan, cap, mattes = root / "plan", root / "cap", root / "mattes"
    assert main(["patterns", "--rig", str(scene), "--images", "24", "--out", str(plan), *Q]) == 0
    assert main(["simulate", str(scene), "--patterns", str(plan), "--out", str(cap), *Q]) == 0
    mattes.mkdir()
    assert main(["matte", str(cap), "--out", str(mattes / "m.npz"), *Q]) == 0
    return root, cap, mattes


def test_views_from_a_capture_and_its_mattes(matted):
    from torchrecon.capture.ground_truth import load_ground_truth, load_ground_truth_mesh

    _, cap, mattes = matted
    views = read_capture_views(cap, mattes)
    assert views.n_views == N_VIEWS and views.image_size == (32, 32)
    assert views.names[2] == "view_002_90deg"
    angles = [float(c.turntable_angle) for c in views.correspondences]
    assert angles == pytest.approx([2 * math.pi * k / N_VIEWS for k in range(N_VIEWS)])
    # the silhouettes are the pixels whose ray hits the object (the capture's ground truth)
    _, gt = load_ground_truth(cap)
    hit = {round(math.degrees(g.turntable_angle), 6): g.arrays["hit"].bool() for g in gt}
    for v, a in enumerate(angles):
        h = hit[round(math.degrees(a), 6)]
        s = views.silhouettes[v]
        iou = float((s & h).sum()) / float((s | h).sum())
        assert iou > 0.7, (v, iou)  # measured 0.77-0.85 at 32 x 32 (a 256 x 256 monitor)
        assert float((s & h).sum()) / float(s.sum()) > 0.8  # measured 0.84-0.97
    # the poses are in the object frame: the true mesh (object frame) projects into each view
    # onto the pixels that the capture's trace saw hit it
    mesh = load_ground_truth_mesh(cap)
    p = torch.as_tensor(mesh.vertices.copy(), dtype=views.K.dtype)
    cams = views.cameras
    for v, a in enumerate(angles):
        uv, z = cams[v].project(p[None])
        ij = uv[0].round().long()
        h = hit[round(math.degrees(a), 6)]
        h = torch.nn.functional.max_pool2d(h[None, None].float(), 3, 1, 1)[0, 0] > 0
        ok = h[ij[:, 1].clamp(0, 31), ij[:, 0].clamp(0, 31)]
        assert float(ok.float().mean()) > 0.99, (v, float(ok.float().mean()))
    # and the hull of the mattes' silhouettes is one (loosened: their IoU with its projection
    # is 0.80-0.88 at 32 x 32, ragged where the deflection is small)
    grid = auto_grid(views, 32)
    hull = visual_hull(
        views.silhouettes, views.K, views.T_world_cam, grid, min_iou=0.5, max_drop=0.5
    )
    assert hull.volume > 0


def test_capture_errors(matted, tmp_path, capsys):
    _, cap, mattes = matted
    some = sorted(mattes.glob("*.npz"))
    with pytest.raises(FormatError, match="expected a matte of view 0 at monitor position 1"):
        read_capture_views(cap, [f for f in some if "view0.pos1" not in f.name])
    with pytest.raises(FormatError, match="found none"):
        read_capture_views(cap, tmp_path)
    out = tmp_path / "out"
    assert main(["fullmodel", str(cap), "--out", str(out), *Q]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs --mattes" in err
    assert not out.exists()


def test_cli_reads_a_capture(matted, tmp_path, capsys):
    """The command reads the capture and its mattes and carves the hull; at 32 x 32 the surface
    stage then refuses the only pair (docs/fullmodel.md: its ray meeting test), which must be
    one line and leave no output."""
    _, cap, mattes = matted
    out = tmp_path / "out"
    argv = ["fullmodel", str(cap), "--mattes", str(mattes), "--out", str(out),
            "--resolution", "32", "--rounds", "1", "--pairs", "1", "--previews", "1",
            "--set", "min_iou=0.5", "--set", "max_drop=0.5", *Q]  # fmt: skip
    code = main(argv)
    err = capsys.readouterr().err.strip()
    # deterministic (seeded capture): the refusal, in one line, with nothing written
    assert code == 2 and len(err.splitlines()) == 1 and "pairs:" in err, err
    assert not out.exists()
    wrong = ["fullmodel", str(tmp_path), "--mattes", str(mattes), "--out", str(out), *Q]
    assert main(wrong) == 2
    assert "expected INPUT to be a capture folder" in capsys.readouterr().err
