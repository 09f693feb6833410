"""The recipes of docs/recipes.md run as written (at a smaller size): capture -> mattes ->
surfaces through the command line only."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from torchrecon.cli import main

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "configs" / "scenes" / "sphere_turntable.yaml"


def _recipe_commands() -> list[str]:
    text = (ROOT / "docs" / "recipes.md").read_text()
    block = text.split("```bash", 1)[1].split("```", 1)[0]
    lines = [ln for ln in block.replace("\\\n", " ").splitlines() if ln.strip()]
    return [ln.strip() for ln in lines if not ln.lstrip().startswith("#")]


def test_the_doc_names_this_scene_and_four_commands():
    cmds = _recipe_commands()
    assert [c.split()[1] for c in cmds] == ["patterns", "simulate", "matte", "surface"]
    assert all("configs/scenes/sphere_turntable.yaml" in c for c in cmds[:2])


@pytest.mark.slow
def test_capture_to_surfaces(tmp_path, capsys):
    scene = yaml.safe_load(SCENE.read_text())
    scene["rig"]["camera"].update(width=64, height=64)
    scene["rig"]["monitor"].update(n_rows=256, n_cols=256)
    small = tmp_path / "scene.yaml"
    small.write_text(yaml.safe_dump(scene))
    runs = tmp_path / "runs"
    cmds = [
        c.replace("configs/scenes/sphere_turntable.yaml", str(small))
        .replace("--images 160", "--images 120")
        .replace("runs/", f"{runs}/")
        for c in _recipe_commands()
    ]
    for c in cmds:
        argv = c.split()[1:] + ["--quiet"]
        if argv[0] == "surface":
            argv += ["--scale", "0.3"]
        assert main(argv) == 0, c
    summary = json.loads((runs / "surf" / "summary.json").read_text())
    # reached: 1.4557 (64 x 64, 120 photographs, a third of the iterations): the recipe's chain
    # works end to end; the stage's accuracy is the surface benchmark's to judge
    assert abs(summary["ior"] - 1.5) < 0.05
    assert (runs / "surf" / "report.html").is_file()
    assert sorted(p.name for p in runs.glob("m.view*.npz")) == [
        "m.view0.pos0.npz", "m.view0.pos1.npz", "m.view1.pos0.npz", "m.view1.pos1.npz"
    ]  # fmt: skip
