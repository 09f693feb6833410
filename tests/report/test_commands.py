"""``--report`` on the stage commands writes a report next to their outputs."""

from __future__ import annotations

import re

from tests.surface.conftest import make_scene
from torchrecon.cli import main
from torchrecon.surface.synthetic import view_correspondences


def _check(out, *words):
    html = (out / "report.html").read_text()
    for src in re.findall(r'src="([^"]+)"', html):
        assert (out / src).is_file(), src
    for w in words:
        assert w in html, w
    return html


def test_tof_report(tmp_path, capsys):
    pair, out = tmp_path / "pair", tmp_path / "res"
    assert main(["simulate-tof", "--random", "3", "--supersample", "1", "--out", str(pair)]) == 0
    args = [str(pair / "view1.npz"), str(pair / "view2.npz"), "--pose", str(pair / "pose.json")]
    assert main(["tof", *args, "--out", str(out), "--report", "--threads", "1"]) == 0
    assert "report ->" in capsys.readouterr().out
    _check(out, "ToF glass detection", "tof_overlay.png", "Resolved settings")


def test_surface_report(tmp_path, capsys):
    rig, _, gts = make_scene("sphere", 16)
    views = [view_correspondences(g, rig) for g in gts]
    views[0].save(tmp_path / "front.npz")
    views[1].save(tmp_path / "back.npz")
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("strides: [1]\niters: [3]\nsearch_rounds: 0\n")
    out = tmp_path / "out"
    rc = main(["surface", str(tmp_path), "--out", str(out), "--config", str(cfg), "--quiet",
               "--report"])  # fmt: skip
    assert rc == 0 and "report ->" in capsys.readouterr().out
    _check(out, "depth_0.png", "energy.png", '<canvas class="viewer"', "Resolved settings")


def test_matte_report(tmp_path, capsys):
    from tests.matting.conftest import TINY_SCENE  # the matting tests' tiny rig

    scene, plan, cap = tmp_path / "tiny.yaml", tmp_path / "plan", tmp_path / "cap"
    scene.write_text(TINY_SCENE)
    assert main(["patterns", "--rig", str(scene), "--images", "40", "--out", str(plan),
                 "--quiet"]) == 0  # fmt: skip
    assert main(["simulate", str(scene), "--patterns", str(plan), "--out", str(cap),
                 "--quiet"]) == 0  # fmt: skip
    out = tmp_path / "m" / "m.npz"
    assert main(["matte", str(cap), "--out", str(out), "--quiet", "--report"]) == 0
    assert "matte: report ->" in capsys.readouterr().out
    _check(out.parent, "Environment matte: m.npz", "rho.png", "flow.png", "frames.png")
