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
