"""The one rig reader behind every ``--rig``: rig files, captures and virtual-lab YAMLs."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchrecon.capture.format import CaptureManifest
from torchrecon.capture.rig import RigCalib, RigFile, load_rig_calib
from torchrecon.cli import main
from torchrecon.errors import FormatError
from torchrecon.sim.scenes import load_rig

RIG_YAML = Path(__file__).resolve().parents[2] / "configs" / "rigs" / "default.yaml"


def _patterns(rig: Path, out: Path) -> CaptureManifest:
    assert (
        main(["patterns", "--rig", str(rig), "--images", "40", "--out", str(out), "--quiet"]) == 0
    )
    return CaptureManifest.load(out)


def test_virtual_rig_calibration_is_exact():
    rig = load_rig(RIG_YAML)
    calib = RigCalib.from_virtual_rig(rig)
    assert calib.monitor.n_rows == rig.monitor.n_rows
    assert calib.monitor.n_cols == rig.monitor.n_cols
    assert len(calib.cameras) == rig.cameras.batch_size
    torch.testing.assert_close(calib.cameras[0].K, rig.cameras.K[0].double().cpu())


def test_patterns_reads_the_rig_file_calibrate_writes(tmp_path):
    """``patterns --rig rig.json`` (the file ``calibrate`` writes) gives the same plan folder as
    the YAML it was made from, and so does a capture folder."""
    calib = RigCalib.from_virtual_rig(load_rig(RIG_YAML))
    RigFile(cameras=calib.cameras, monitor=calib.monitor, turntable=calib.turntable).save(
        tmp_path / "rig.json"
    )
    from_yaml = _patterns(RIG_YAML, tmp_path / "a")
    from_json = _patterns(tmp_path / "rig.json", tmp_path / "b")
    from_capture = _patterns(tmp_path / "a", tmp_path / "c")
    for m in (from_json, from_capture):
        assert m.to_json()["cameras"] == from_yaml.to_json()["cameras"]
        assert m.to_json()["monitor"] == from_yaml.to_json()["monitor"]
        assert [f.pattern for f in m.frames] == [f.pattern for f in from_yaml.frames]


def test_rig_file_without_monitor_is_refused(tmp_path, capsys):
    calib = RigCalib.from_virtual_rig(load_rig(RIG_YAML))
    RigFile(cameras=calib.cameras).save(tmp_path / "rig.json")
    args = ["patterns", "--rig", str(tmp_path / "rig.json"), "--images", "40"]
    assert main([*args, "--out", str(tmp_path / "p")]) != 0
    err = capsys.readouterr().err
    assert "calibrated monitor" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p" / "capture.json").exists()


def test_unknown_rig_suffix(tmp_path):
    (tmp_path / "rig.txt").write_text("{}")
    with pytest.raises(FormatError, match=r"expected a rig file \(.json\).*found suffix '.txt'"):
        load_rig_calib(tmp_path / "rig.txt")
    assert load_rig_calib(None) == RigCalib()
