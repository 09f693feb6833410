"""The README's first command: ``torchrecon demo`` runs the pipeline on the virtual lab."""

from __future__ import annotations

import re

import pytest

import torchrecon.cli.demo as demo
from torchrecon.cli import main
from torchrecon.matting.matte import Matte


@pytest.mark.slow
def test_demo_matting_end_to_end(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--images", "100", "--stages", "matting"]) == 0
    text = capsys.readouterr().out
    psnr = float(re.search(r"PSNR ([\d.]+) dB inside the object", text).group(1))
    err = float(re.search(r"median screen-point error ([\d.]+) monitor px", text).group(1))
    # what 100 photographs reach at this size (about 36-37 dB, 0.17 px)
    assert psnr > 34.0 and err < 0.3, text
    matte = Matte.load(tmp_path / "matte.npz")
    assert matte.valid.float().mean() > 0.9
    for name in (
        "capture/capture.json",
        "plan/capture.json",
        "matting_capture/capture.json",
        "composite.png",
    ):
        assert (tmp_path / name).is_file(), name
    # the summary table names every figure of the stage
    assert re.search(r"matting\s+composite PSNR inside the object \(dB\)\s+[\d.]+", text)


@pytest.mark.slow
def test_demo_tof_with_report(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--stages", "tof", "--report", "--quiet"]) == 0
    text = capsys.readouterr().out
    # the example scene has two glasses; the detector finds both
    assert re.search(r"tof\s+glasses detected\s+2 of 2", text), text
    cm = float(re.search(r"median cylinder-centre error \(cm\)\s+([\d.]+)", text).group(1))
    assert cm < 1.0
    size = float(re.search(r"report: .*report.html \(([\d.]+) MB", text).group(1))
    assert 0 < size < 20
    html = (tmp_path / "report.html").read_text()
    assert "ToF glass detection" in html and "Figures of merit" in html
    for name in ("detections.json", "overlay.png", "view1.npz"):
        assert (tmp_path / "tof" / name).is_file(), name


def test_demo_interrupted_says_what_it_kept(tmp_path, capsys, monkeypatch):
    def interrupted(args, out, rep, rows, kept):
        kept.append(str(out / "tof"))
        raise KeyboardInterrupt

    monkeypatch.setitem(demo.STAGES_RUN, "tof", interrupted)
    assert main(["demo", "--out", str(tmp_path), "--stages", "tof", "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "interrupted; kept:" in err and str(tmp_path / "tof") in err
    assert "--overwrite" in err and "Traceback" not in err


def test_demo_refuses_unknown_stages(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--stages", "matting,fly"]) == 2
    assert "expected a comma-separated list" in capsys.readouterr().err


def test_demo_refuses_a_used_folder(tmp_path, capsys):
    (tmp_path / "x").write_text("busy")
    assert main(["demo", "--out", str(tmp_path)]) == 2
    assert "--overwrite" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_fullmodel_with_report(tmp_path, capsys, monkeypatch):
    """The full-model stage of the demo (made smaller): its line, its rows, its report section."""
    from torchrecon.cli import demo

    small = {"views": 16, "size": 64, "resolution": 32, "pairs": 1, "stride": 1, "rounds": 1}
    monkeypatch.setattr(demo, "FULLMODEL_QUICK", small)
    args = ["demo", "--out", str(tmp_path), "--stages", "fullmodel", "--quick", "--report"]
    assert main([*args, "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "3. full model: 'turntable_bowl', 16 views of 64x64" in out
    assert "Chamfer, final mesh (mm)" in out and "final / hull Chamfer" in out
    assert (tmp_path / "fullmodel" / "model.glb").is_file()
    html = (tmp_path / "report.html").read_text()
    assert "Full model from a turntable capture" in html and "not built yet" not in html
