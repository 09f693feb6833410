"""``torchrecon dataset make`` / ``check``: outputs, resuming, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

from torchrecon.cli import main
from torchrecon.data import VirtualLabDataset, make_sample

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "datasets" / "prior64.yaml"
SMALL = ["--set", "size=12", "--set", "shard_size=2"]


def test_make_check_and_resume(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["dataset", "make", str(CONFIG), "--n", "3", "--out", str(out), *SMALL,
                 "--quiet"]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "3 samples in 2 shards (2 made, 0 complete already)" in text and "samples/s" in text
    doc = json.loads((out / "settings.json").read_text())
    assert doc["command"] == "dataset make" and doc["settings"]["config"]["size"] == 12
    ds = VirtualLabDataset(out)
    assert ds.config.size == 12 and float(ds[2]["ior"]) == float(make_sample(ds.config, 2)["ior"])
    assert main(["dataset", "make", str(CONFIG), "--n", "3", "--out", str(out), *SMALL,
                 "--quiet"]) == 0  # fmt: skip
    assert "(0 made, 2 complete already)" in capsys.readouterr().out
    assert main(["dataset", "check", str(out)]) == 0
    assert "all complete" in capsys.readouterr().out


def test_bad_input_is_one_line(tmp_path, capsys):
    out = tmp_path / "ds"
    assert main(["dataset", "make", str(CONFIG), "--n", "2", "--out", str(out), *SMALL,
                 "--quiet"]) == 0  # fmt: skip
    capsys.readouterr()
    # another config into the same folder
    assert main(["dataset", "make", str(CONFIG), "--n", "2", "--out", str(out), *SMALL,
                 "--set", "seed=5", "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "another config" in err and "--overwrite" in err
    # a truncated shard
    shard = out / "shard-00000.npz"
    shard.write_bytes(shard.read_bytes()[:100])
    assert main(["dataset", "check", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "shard-00000.npz" in err and "truncated" in err
    # a typo'd override names the override
    assert main(["dataset", "make", str(CONFIG), "--n", "2", "--out", str(out),
                 "--set", "sise=3"]) == 2  # fmt: skip
    assert "--set: unknown field 'sise'" in capsys.readouterr().err
