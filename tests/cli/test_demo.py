"""The README's first command: ``torchrecon demo`` runs the pipeline on the virtual lab."""

from __future__ import annotations

import re

import pytest

from torchrecon.cli import main
from torchrecon.matting.matte import Matte


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--images", "100"]) == 0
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


def test_demo_refuses_a_used_folder(tmp_path, capsys):
    (tmp_path / "x").write_text("busy")
    assert main(["demo", "--out", str(tmp_path)]) == 2
    assert "--overwrite" in capsys.readouterr().err
