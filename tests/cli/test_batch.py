"""``torchrecon batch``: checked job lists, resumable jobs, failures not marked done, Ray = local."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import torch

from torchrecon.cli import main
from torchrecon.data import DatasetConfig, OnTheFlyDataset, sample_views

CFG = DatasetConfig(size=32, noise_px=(0.0, 0.0))
SHORT = ["--scale", "0.05", "--set", "strides=[2, 1]", "--set", "iters=[20, 10]", "--set",
         "search_rounds=0", "--set", "refine_levels=[]", "--threads", "1"]  # fmt: skip


def _jobs(tmp_path, n=2, bad=False, extra=()):
    fly = OnTheFlyDataset(CFG, n)
    jobs = []
    for i in range(n):
        views = sample_views(fly[i], CFG, torch.float32)
        d = tmp_path / f"obj{i}"
        d.mkdir(exist_ok=True)
        views[0].save(d / "front.npz")
        views[1].save(d / "back.npz")
        jobs.append({"name": f"obj{i}", "command": "surface", "inputs": [f"obj{i}"],
                     "args": SHORT + list(extra)})  # fmt: skip
    if bad:
        jobs.append({"name": "broken", "command": "surface", "inputs": ["obj0"],
                     "args": ["--set", "strides=[0]"]})  # fmt: skip
    path = tmp_path / "jobs.yaml"
    path.write_text(json.dumps({"format": "torchrecon.batch", "version": 1, "out": "out",
                                "jobs": jobs}))  # fmt: skip
    return path


@pytest.mark.slow
def test_batch_runs_resumes_and_never_marks_a_failure_done(tmp_path, capsys):
    path = _jobs(tmp_path, bad=True)
    assert main(["batch", str(path)]) == 1  # one job failed
    text = capsys.readouterr().out
    assert "2 of 3 jobs done" in text
    out = tmp_path / "out"
    assert (out / "obj0" / "job.json").is_file() and (out / "obj1" / "surface.npz").is_file()
    assert not (out / "broken" / "job.json").exists()
    summary = json.loads((out / "batch.json").read_text())
    status = {r["name"]: r["status"] for r in summary["jobs"]}
    assert status == {"obj0": "done", "obj1": "done", "broken": "failed"}
    assert "strides" in [r for r in summary["jobs"] if r["name"] == "broken"][0]["figures"]
    # a rerun runs only what is not done
    assert main(["batch", str(path)]) == 1
    text = capsys.readouterr().out
    assert "batch: broken: failed" in text and "batch: obj0:" not in text
    assert "done (before)" in text


def test_missing_capture_is_one_line_and_nothing_runs(tmp_path, capsys):
    path = _jobs(tmp_path, n=1)
    doc = json.loads(path.read_text())
    doc["jobs"].append({"name": "gone", "command": "surface", "inputs": ["nowhere"]})
    path.write_text(json.dumps(doc))
    assert main(["batch", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "job 1 (gone): input" in err and "nowhere" in err
    assert not (tmp_path / "out").exists()
    doc["jobs"][1] = {"name": "x", "command": "teleport", "inputs": []}
    path.write_text(json.dumps(doc))
    assert main(["batch", str(path)]) == 2
    assert "field 'command': expected one of" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed")
def test_ray_batch_equals_local_bit_for_bit(tmp_path, capsys):
    path = _jobs(tmp_path)
    assert main(["batch", str(path), "--out", str(tmp_path / "local")]) == 0
    assert main(["batch", str(path), "--out", str(tmp_path / "ray"), "--executor", "ray",
                 "--workers", "2"]) == 0  # fmt: skip
    for name in ("obj0", "obj1"):
        a = np.load(tmp_path / "local" / name / "surface.npz")
        b = np.load(tmp_path / "ray" / name / "surface.npz")
        assert set(a.files) == set(b.files)
        for k in a.files:
            if k != "header":  # the header holds the elapsed time
                assert np.array_equal(a[k], b[k]), (name, k)
        for ply in ("front.ply", "back.ply"):
            assert (tmp_path / "local" / name / ply).read_bytes() == (
                tmp_path / "ray" / name / ply
            ).read_bytes()
