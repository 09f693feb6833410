"""``torchrecon fullmodel``: end to end on tiny views folders, and each bad input refused in one
line with nothing written."""

from __future__ import annotations

import json
import math

import pytest
import torch

from torchrecon.cli import main
from torchrecon.fullmodel import TurntableViews, write_views_folder
from torchrecon.geometry.cameras import PinholeCamera

R = 0.04


def ring_views(V: int = 12, size: int = 48, shift_view: int | None = None) -> TurntableViews:
    """Exact silhouettes of a sphere seen by ``V`` cameras on a ring about z, alternately 0.3 rad
    above and below it; ``shift_view``: that view sees the sphere moved up by a quarter radius."""
    a = torch.arange(V, dtype=torch.float64) * 2 * math.pi / V
    el = torch.where(torch.arange(V) % 2 == 0, 0.3, -0.3).to(torch.float64)
    eye = 0.3 * torch.stack(
        [torch.cos(a) * torch.cos(el), torch.sin(a) * torch.cos(el), torch.sin(el)], -1
    )
    cams = PinholeCamera.looking_at(eye, torch.zeros_like(eye), size, size, math.radians(30.0))
    o, d = cams.pixel_rays()
    o, d = o[..., 0, :], d[..., 0, :]
    c = torch.zeros(V, 1, 1, 3, dtype=torch.float64)
    if shift_view is not None:
        c[shift_view, ..., 2] = 0.25 * R  # up: across the line of sight
    oc = o - c
    d = d / d.norm(dim=-1, keepdim=True)
    b = (oc * d).sum(-1)
    sil = b * b - ((oc * oc).sum(-1) - R * R) > 0
    return TurntableViews(sil, cams.K, cams.T_world_cam)


def _run(tmp_path, folder, *extra):
    out = tmp_path / "out"
    rc = main(["fullmodel", str(folder), "--out", str(out), "--quiet", *extra])
    return rc, out


@pytest.mark.slow
def test_cli_end_to_end_on_silhouettes(tmp_path, capsys):
    import trimesh

    folder = tmp_path / "views"
    write_views_folder(ring_views(), folder)
    truth = trimesh.creation.icosphere(subdivisions=4, radius=R)
    truth.export(tmp_path / "truth.ply")
    rc, out = _run(
        tmp_path, folder, "--resolution", "48", "--rounds", "1", "--previews", "2",
        "--truth", str(tmp_path / "truth.ply"), "--set", "silhouette.inner_iters=8", "--report",
    )  # fmt: skip
    assert rc == 0
    for name in (
        "hull.ply",
        "model.ply",
        "model.obj",
        "model.glb",
        "summary.json",
        "settings.json",
    ):
        assert (out / name).is_file(), name
    assert sorted(p.name for p in (out / "previews").iterdir()) == ["view_00.png", "view_01.png"]
    model = trimesh.load(out / "model.ply", force="mesh")
    assert model.is_watertight
    summary = json.loads((out / "summary.json").read_text())
    stages = [s["stage"] for s in summary["stages"]]
    assert stages == ["hull", "silhouette", "mesh"]  # no correspondences: no pairs, no refraction
    errs = {s["stage"]: s["errors"] for s in summary["stages"]}
    # the silhouettes are exact, so the model stays within a few voxels (2.2 mm) of the sphere
    assert errs["mesh"]["chamfer_mm"] < 2.0
    settings = json.loads((out / "settings.json").read_text())
    assert (
        settings["command"] == "fullmodel" and settings["settings"]["settings"]["resolution"] == 48
    )
    printed = capsys.readouterr().out
    assert "Chamfer mm" in printed and "mesh" in printed
    html = (out / "report.html").read_text()
    assert "Full model from a turntable capture" in html
    assets = {p.name for p in (out / "report_assets").iterdir()}
    assert {"fullmodel_previews.png", "fullmodel_stages.json"} <= assets, assets


def _refused(tmp_path, capsys, views_or_folder, *extra, match):
    folder = views_or_folder
    if isinstance(views_or_folder, TurntableViews):
        folder = tmp_path / "views"
        write_views_folder(views_or_folder, folder)
    rc, out = _run(tmp_path, folder, "--resolution", "32", *extra)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and match in err, err
    assert not (out / "model.ply").exists() and not (out / "hull.ply").exists()
    return err


def test_too_few_views(tmp_path, capsys):
    _refused(tmp_path, capsys, ring_views(V=4), match="expected at least 8 views")


def test_empty_silhouette(tmp_path, capsys):
    v = ring_views()
    v.silhouettes[3] = False
    err = _refused(tmp_path, capsys, v, match="empty")
    assert "view_003" in err


def test_silhouettes_that_disagree(tmp_path, capsys):
    err = _refused(
        tmp_path, capsys, ring_views(shift_view=5), "--resolution", "48", match="disagreeing"
    )
    assert "view_005" in err


def test_grid_without_the_object(tmp_path, capsys):
    _refused(
        tmp_path, capsys, ring_views(), "--set", "bounds=[-0.02,-0.02,-0.02,0.02,0.02,0.02]",
        match="contains the object",
    )  # fmt: skip


def test_correspondences_from_another_camera(tmp_path, capsys):
    from torchrecon.surface.synthetic import SyntheticRig, sphere, trace_view, view_correspondences

    rig = SyntheticRig(width=16, height=16)
    gs = [trace_view(sphere(), rig, 1.5, a) for a in (0.0, math.pi)]
    views = TurntableViews(
        torch.stack([g.object_mask for g in gs]),
        torch.stack([g.camera.K[0] for g in gs]),
        torch.stack([g.camera.T_world_cam[0] for g in gs]),
        [view_correspondences(g, rig) for g in gs],
    )
    folder = tmp_path / "views"
    write_views_folder(views, folder)
    index = json.loads((folder / "views.json").read_text())
    index["views"][1]["T_world_cam"][0][3] += 0.01  # the pose of view 1 moved by 1 cm
    (folder / "views.json").write_text(json.dumps(index))
    err = _refused(tmp_path, capsys, folder, match="correspondences taken by the view's camera")
    assert "view_001" in err


def test_bounded_flags(capsys):
    with pytest.raises(SystemExit):
        main(["fullmodel", "x", "--out", "y", "--resolution", "4"])
    assert "expected an integer in [16, 512]" in capsys.readouterr().err
