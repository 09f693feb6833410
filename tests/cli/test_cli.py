"""The CLI as a user meets it: help, one-line errors, exit codes."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from torchrecon.cli import build_parser, main


def _subcommands() -> set[str]:
    parser = build_parser()
    for action in parser._actions:
        if action.dest == "command":
            return set(action.choices)
    return set()


class TestHelp:
    def test_lists_subcommands(self, capsys):
        with pytest.raises(SystemExit) as exc:
            main(["--help"])
        assert exc.value.code == 0
        text = capsys.readouterr().out
        for name in ("simulate", "demo"):
            assert name in text

    def test_every_subcommand_has_help(self, capsys):
        for name in sorted(_subcommands()):
            with pytest.raises(SystemExit) as exc:
                main([name, "--help"])
            assert exc.value.code == 0, name
            assert "usage: torchrecon" in capsys.readouterr().out

    def test_no_command_prints_help(self, capsys):
        assert main([]) == 0
        assert "COMMAND" in capsys.readouterr().out

    def test_console_script_module(self):
        proc = subprocess.run(
            [sys.executable, "-m", "torchrecon", "--version"], capture_output=True, text=True
        )
        assert proc.returncode == 0 and proc.stdout.startswith("torchrecon ")


class TestUserErrors:
    def test_missing_scene_is_one_line(self, tmp_path):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "torchrecon",
                "simulate",
                str(tmp_path / "none.yaml"),
                "--patterns",
                "black",
                "--out",
                str(tmp_path / "o"),
            ],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 2
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, proc.stderr
        assert lines[0].startswith("torchrecon simulate: error:") and "none.yaml" in lines[0]
        assert "Traceback" not in proc.stderr

    def test_os_error_is_one_line(self, tmp_path):
        scenes = Path(__file__).resolve().parents[2] / "configs" / "scenes"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "torchrecon",
                "simulate",
                str(scenes / "sphere.yaml"),
                "--patterns",
                "black",
                "--out",
                "/dev/null/x",
                "--set",
                "rig.camera.width=8",
                "--set",
                "rig.camera.height=6",
                "--quiet",
            ],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


class TestSettingsErrors:
    """Settings a command line gets wrong are refused in one line naming what is wrong."""

    def _err(self, capsys, argv):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        return err[0]

    def test_typo_in_set_names_the_override(self, tmp_path, capsys):
        scene = Path(__file__).resolve().parents[2] / "configs" / "scenes" / "sphere.yaml"
        argv = ["simulate", str(scene), "--patterns", "black", "--out", str(tmp_path / "o")]
        msg = self._err(capsys, [*argv, "--set", "rig.camera.widht=8", "--quiet"])
        assert msg.startswith("torchrecon simulate: error: --set rig.camera.widht: unknown field")
        assert not (tmp_path / "o").exists()

    def test_negative_noise_is_refused(self, tmp_path, capsys):
        scene = Path(__file__).resolve().parents[2] / "configs" / "scenes" / "sphere.yaml"
        argv = ["simulate", str(scene), "--patterns", "black", "--out", str(tmp_path / "o")]
        with pytest.raises(SystemExit) as info:
            main([*argv, "--noise", "-1"])
        err = capsys.readouterr().err
        assert info.value.code == 2 and "Traceback" not in err
        assert "argument --noise: expected a number >= 0, found -1" in err


class TestResolvedSettings:
    """Every command writes the settings it ran with next to its outputs."""

    def test_simulate_and_patterns(self, tmp_path, capsys):
        import json

        scene = Path(__file__).resolve().parents[2] / "configs" / "scenes" / "sphere.yaml"
        small = ["--set", "rig.camera.width=8", "--set", "rig.camera.height=6"]
        plan = tmp_path / "plan"
        assert main(["patterns", "--rig", str(scene), "--images", "12", "--out", str(plan),
                     "--seed", "3", "--quiet"]) == 0  # fmt: skip
        doc = json.loads((plan / "settings.json").read_text())
        assert doc["format"] == "torchrecon.settings" and doc["command"] == "patterns"
        assert doc["settings"]["images"] == 12 and doc["settings"]["seed"] == 3
        assert doc["settings"]["rig"] == str(scene)
        cap = tmp_path / "cap"
        argv = ["simulate", str(scene), "--patterns", "black", "white", "--out", str(cap)]
        assert main([*argv, *small, "--noise", "0.01", "--cameras", "0", "--quiet"]) == 0
        s = json.loads((cap / "settings.json").read_text())["settings"]
        assert s["overrides"] == {"rig": {"camera": {"width": 8, "height": 6}}}
        assert s["noise"] == 0.01 and s["cameras"] == [0] and s["patterns"] == ["black", "white"]
        # the capture itself still reads as before
        from torchrecon.capture.format import Capture

        assert len(Capture.open(cap).manifest.frames) >= 2
