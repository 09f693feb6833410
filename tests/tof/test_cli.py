"""The CLI end to end on a simulated pair."""

from __future__ import annotations

import json

import pytest
import trimesh

from torchrecon.cli import main
from torchrecon.tof.pipeline import ToFConfig, default_config_path, load_config


def test_simulate_then_detect(tmp_path, capsys, monkeypatch):
    sim = tmp_path / "pair"
    assert (
        main(
            [
                "simulate-tof",
                "--scene",
                "configs/tof/example_scene.yaml",
                "--out",
                str(sim),
                "--supersample",
                "1",
            ]
        )
        == 0
    )
    out = tmp_path / "out"
    argv = [
        "tof",
        str(sim / "view1.npz"),
        str(sim / "view2.npz"),
        "--pose",
        str(sim / "pose.json"),
        "--out",
        str(out),
        "--threads",
        "1",
    ]
    capsys.readouterr()
    assert main(argv) == 0
    printed = capsys.readouterr().out.splitlines()
    doc = json.loads((out / "detections.json").read_text())
    assert doc["format"] == "torchrecon.tof_detections" and doc["version"] == 1
    transparent = [d for d in doc["detections"] if d["verdict"] == "transparent"]
    assert len(transparent) >= 1
    assert all(
        set(d["scores"]) == {"offset", "rotation", "scale", "between", "plane_angle", "twist"}
        for d in transparent
    )
    cloud = trimesh.load(out / "detections.ply")
    assert len(cloud.vertices) == sum(d["n_points"] for d in transparent)
    assert (out / "overlay.png").stat().st_size > 1000
    assert (out / "cylinders.ply").is_file() and (out / "config.yaml").is_file()
    settings = json.loads((out / "settings.json").read_text())
    assert settings["format"] == "torchrecon.settings" and settings["command"] == "tof"
    assert settings["settings"]["threads"] == 1
    assert ToFConfig.from_dict(settings["settings"]["config"]) == load_config(default_config_path())
    # the ground truth written by simulate-tof: the glass is found within 2 cm
    gt = json.loads((sim / "ground_truth.json").read_text())
    glass = [o for o in gt["objects"] if o["kind"] == "glass"][0]
    best = min(
        sum((a - b) ** 2 for a, b in zip(d["cylinder"]["center"], glass["centroid_view1"])) ** 0.5
        for d in transparent
    )
    assert best < 0.02
    # every printed coordinate names its frame and units
    centres = [line for line in printed if "centre (x, y, z)" in line]
    assert len(centres) == sum(d["cylinder"] is not None for d in transparent) >= 1
    assert all("m (view-1 camera frame)" in line for line in centres)
    assert any("view-1 camera frame (OpenCV: x right, y down, z forward" in ln for ln in printed)
    capsys.readouterr()
    # no silent overwrite
    assert main(argv) == 2
    assert "exists (pass --overwrite" in capsys.readouterr().err
    # the overlay's labels are the whole verdicts, not cut
    import cv2

    labels, put = [], cv2.putText
    monkeypatch.setattr(
        cv2, "putText", lambda img, text, *a: labels.append(text) or put(img, text, *a)
    )
    assert main(argv + ["--overwrite"]) == 0
    verdicts = sorted(d["verdict"].replace("_", " ") for d in doc["detections"])
    assert sorted(labels) == verdicts and "transparent" in labels


def test_bad_pose_file_is_one_line(tmp_path, capsys):
    sim = tmp_path / "pair"
    assert main(["simulate-tof", "--random", "3", "--out", str(sim), "--supersample", "1"]) == 0
    bad = tmp_path / "pose.json"
    bad.write_text(json.dumps({"T_view1_view2": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}))
    capsys.readouterr()
    rc = main(
        [
            "tof",
            str(sim / "view1.npz"),
            str(sim / "view2.npz"),
            "--pose",
            str(bad),
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "expected a 4x4 matrix" in err


def test_missing_frame(tmp_path, capsys):
    rc = main(
        [
            "tof",
            str(tmp_path / "a.npz"),
            str(tmp_path / "b.npz"),
            "--pose",
            "x.json",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert rc == 2 and "no such file" in capsys.readouterr().err


def _tof_argv(tmp_path, *extra):
    d = str(tmp_path)
    return ["tof", f"{d}/a.npz", f"{d}/b.npz", "--pose", "x.json", "--out", f"{d}/o", *extra]


@pytest.mark.parametrize("threads", ["-1", "0", "two"])
def test_bad_thread_count_is_refused(tmp_path, capsys, threads):
    with pytest.raises(SystemExit) as info:
        main(_tof_argv(tmp_path, "--threads", threads))
    err = capsys.readouterr().err
    assert info.value.code == 2 and "Traceback" not in err
    assert "argument --threads: expected a positive integer, found" in err and threads in err


def test_typo_in_set_names_the_override(tmp_path, capsys):
    rc = main(_tof_argv(tmp_path, "--set", "checks.ofset=2"))
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1
    assert "--set: unknown threshold 'checks.ofset'" in err
    rc = main(_tof_argv(tmp_path, "--set", "match.ecc_iterations=-3"))
    assert (
        rc == 2
        and "field 'match.ecc_iterations': expected >= 1, found -3" in capsys.readouterr().err
    )


def test_simulate_a_family_scene_then_detect(tmp_path, capsys):
    sim = tmp_path / "pair"
    argv = ["simulate-tof", "--random", "3", "--family", "edge", "--out", str(sim)]
    assert main([*argv, "--supersample", "1"]) == 0
    gt = json.loads((sim / "ground_truth.json").read_text())
    assert gt["scene"].startswith("edge_") and gt["objects"]
    settings = json.loads((sim / "settings.json").read_text())
    assert "edge" in json.dumps(settings)
    out = tmp_path / "out"
    rc = main(
        [
            "tof",
            str(sim / "view1.npz"),
            str(sim / "view2.npz"),
            "--pose",
            str(sim / "pose.json"),
            "--out",
            str(out),
            "--threads",
            "1",
        ]
    )
    assert rc == 0
    doc = json.loads((out / "detections.json").read_text())
    assert doc["format"] == "torchrecon.tof_detections"


def test_family_with_a_scene_file_is_one_line(tmp_path, capsys):
    rc = main(
        [
            "simulate-tof",
            "--scene",
            "configs/tof/example_scene.yaml",
            "--family",
            "edge",
            "--out",
            str(tmp_path / "x"),
        ]
    )
    assert rc != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--family" in err[0]


def test_saturated_view_is_one_line_and_writes_nothing(tmp_path, capsys):
    import torch

    from torchrecon.tof_frame import ToFFrame

    sim = tmp_path / "pair"
    argv = ["simulate-tof", "--scene", "configs/tof/example_scene.yaml", "--out", str(sim)]
    assert main([*argv, "--supersample", "1"]) == 0
    f2 = ToFFrame.load(sim / "view2.npz")
    f2.amplitude = torch.ones_like(f2.amplitude)
    f2.save(sim / "view2.npz")
    capsys.readouterr()
    out = tmp_path / "out"
    rc = main(
        [
            "tof",
            str(sim / "view1.npz"),
            str(sim / "view2.npz"),
            "--pose",
            str(sim / "pose.json"),
            "--out",
            str(out),
            "--threads",
            "1",
        ]
    )
    assert rc != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "view 2" in err[0] and "saturated" in err[0]
    assert not out.exists()
