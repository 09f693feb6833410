"""End to end on a tiny rig: patterns -> simulate -> matte -> composite, and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrecon.cli import main
from torchrecon.eval.image import natural_background, psnr
from torchrecon.fileio import read_image, write_image
from torchrecon.matting.config import MattingConfig
from torchrecon.matting.matte import Matte


@pytest.fixture(scope="module")
def captured(tiny_scene_path, tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    plan, cap = root / "plan", root / "cap"
    assert main(_patterns_args(tiny_scene_path, plan)) == 0
    assert (
        main(
            [
                "simulate",
                str(tiny_scene_path),
                "--patterns",
                str(plan),
                "--out",
                str(cap),
                "--quiet",
            ]
        )
        == 0
    )
    return root, plan, cap


@pytest.fixture(scope="module")
def matte_path(captured):
    """A matte of the tiny capture (default settings)."""
    root, _, cap = captured
    out = root / "m_named.npz"
    assert main(["matte", str(cap), "--out", str(out), "--quiet"]) == 0
    return out


def _patterns_args(scene, plan) -> list[str]:
    """``torchrecon patterns`` for the tiny scene's 40-image plan (with its monitor PNGs)."""
    return ["patterns", "--rig", str(scene), "--images", "40", "--out", str(plan), "--quiet",
            "--write-images"]  # fmt: skip


def _edited_copy(cap: Path, dst: Path, edit) -> Path:
    """A copy of the capture ``cap`` at ``dst`` whose capture.json went through ``edit(man, dst)``."""
    shutil.copytree(cap, dst)
    man = json.loads((dst / "capture.json").read_text())
    edit(man, dst)
    (dst / "capture.json").write_text(json.dumps(man))
    return dst


def _matte_error(capture: Path, tmp_path: Path, capsys) -> tuple[int, str]:
    """Exit code and stderr of ``torchrecon matte`` on a capture."""
    rc = main(["matte", str(capture), "--out", str(tmp_path / "m.npz"), "--quiet"])
    return rc, capsys.readouterr().err.strip()


class TestPatternsCommand:
    def test_writes_monitor_images_and_plan(self, captured):
        _, plan, _ = captured
        man = json.loads((plan / "capture.json").read_text())
        assert man["source"] == "patterns" and len(man["frames"]) == 40
        pat = man["patterns"]
        assert pat["scheme"] == "frequency-phase" and pat["display"]["bits"] == 8
        assert len(pat["omega_row"]) == 19 and len(pat["omega_col"]) == 19
        f = man["frames"][5]
        assert f["pattern"]["kind"] == "row" and f["pattern"]["t"] == pat["omega_row"][3]
        img = read_image(plan / f["monitor_image"])
        assert img.shape == (64, 64, 3)
        # 8-bit, gamma pre-compensated: the emitted light is the cosine pattern to 8-bit precision
        t = torch.tensor([f["pattern"]["t"]])
        from torchrecon.matting.plan import CapturePlan

        lin = CapturePlan.from_json(pat).row.values(t)[0]
        assert float((img[:, 0, 0] ** 2.2 - lin).abs().max()) <= 2.2 * 0.5 / 255 + 1e-6
        assert torch.allclose(img * 255, torch.round(img * 255), atol=1e-4)

    def test_refuses_to_overwrite(self, captured, tiny_scene_path, capsys):
        _, plan, _ = captured
        rc = main(_patterns_args(tiny_scene_path, plan))
        assert rc == 2 and "--overwrite" in capsys.readouterr().err


class TestMatteAndComposite:
    def test_end_to_end(self, captured, tiny_trace, capsys):
        root, _, cap = captured
        out = root / "m.npz"
        assert main(["matte", str(cap), "--out", str(out), "--quiet"]) == 0
        line = capsys.readouterr().out.strip().splitlines()[-1]
        assert line.startswith("matte: solved") and "invalid" in line and "mean residual" in line
        bg = natural_background(64, 64, seed=11)
        write_image(root / "bg.png", bg, "png16")
        comp_path = root / "comp.png"
        assert (
            main(["composite", str(out), str(root / "bg.png"), "--out", str(comp_path), "--quiet"])
            == 0
        )
        comp = read_image(comp_path)
        ref = tiny_trace.render(read_image(root / "bg.png"))
        # reached: ~39 dB in the object through PNG round trips (in memory: 39.4)
        assert psnr(comp, ref, tiny_trace.object_mask > 0) > 37.0
        m = Matte.load(out)
        assert m.meta["solver"] == "cs" and m.meta["n_images"] == 40
        settings = json.loads((root / "m.settings.json").read_text())
        assert settings["format"] == "torchrecon.settings" and settings["command"] == "matte"
        assert MattingConfig.from_dict(settings["settings"]["config"]) == MattingConfig()

    def test_missing_frame_named(self, captured, capsys, tmp_path):
        gone = {}

        def drop(man, _):
            gone.update(man["frames"].pop(7))

        bad = _edited_copy(captured[2], tmp_path / "cap", drop)
        rc, err = _matte_error(bad, tmp_path, capsys)
        assert rc == 2 and len(err.splitlines()) == 1
        assert f"missing: row t={gone['pattern']['t']}" in err

    def test_extra_frame_named(self, captured, capsys, tmp_path):
        extra = {}

        def add(man, root):
            extra.update(man["frames"][-1], index=400)
            extra["file"] = man["frames"][0]["file"].replace("0000", "x")
            free = [t for t in range(33) if t not in man["patterns"]["omega_col"]]
            extra["pattern"] = {"kind": "col", "t": 31 if 31 in free else free[0]}
            shutil.copy(root / man["frames"][0]["file"], root / extra["file"])
            man["frames"].append(extra)

        bad = _edited_copy(captured[2], tmp_path / "cap", add)
        rc, err = _matte_error(bad, tmp_path, capsys)
        assert (
            rc == 2
            and f"extra frames: frame 400 (col t={extra['pattern']['t']}, not in the plan)" in err
        )

    def test_wrong_frame_size(self, captured, capsys, tmp_path):
        def shrink(man, root):
            write_image(root / man["frames"][3]["file"], np.zeros((10, 12, 3), np.float32), "png16")

        bad = _edited_copy(captured[2], tmp_path / "cap", shrink)
        rc, err = _matte_error(bad, tmp_path, capsys)
        assert rc == 2 and "is 12x10, expected 48x36" in err

    def test_unknown_scheme_and_version(self, captured, capsys, tmp_path):
        for field, value, msg in (
            ("scheme", "gray-code", "expected scheme 'frequency-phase', found 'gray-code'"),
            ("version", 3, "expected plan version 1, found 3"),
        ):

            def set_field(man, _, field=field, value=value):
                man["patterns"][field] = value

            bad = _edited_copy(captured[2], tmp_path / f"cap_{field}", set_field)
            rc, err = _matte_error(bad, tmp_path, capsys)
            assert rc == 2 and msg in err

    def test_summary_names_pixels_and_pixel_channels(self, captured, tmp_path, capsys):
        """The summary counts pixels where it says pixels and pixel-channels where it says so."""
        _, _, cap = captured
        out = tmp_path / "m.npz"
        assert main(["matte", str(cap), "--out", str(out), "--quiet"]) == 0
        line = capsys.readouterr().out.strip().splitlines()[-1]
        m = Matte.load(out)
        s = m.summary()
        assert s["pixels"] == m.shape[0] * m.shape[1]
        valid = int(m.valid.sum())
        assert f"solved {s['solved']} of {m.valid[..., 0].numel()} pixels (" in line
        assert f"; {valid} of {m.valid.numel()} pixel-channels (3 per pixel) valid;" in line
        assert f"invalid {int((~m.valid.all(-1)).sum())} pixels (" in line
        assert "x 3 channels" not in line and 0 < valid < m.valid.numel()

    def test_composite_named_background_and_fit(self, captured, matte_path, capsys):
        """A named background needs no file and equals the file of the same image; an image of
        another aspect ratio is centre-cropped by default (not stretched), and the line says so."""
        root, out = captured[0], matte_path
        m = Matte.load(out)
        comp = root / "named.npy"
        argv = ["composite", str(out), "natural:11", "--out", str(comp), "--quiet"]
        assert main(argv) == 0
        assert "named background 'natural:11'" in capsys.readouterr().out
        expected = m.composite(natural_background(64, 64, seed=11))
        torch.testing.assert_close(torch.from_numpy(np.load(comp)), expected)
        assert main(["composite", str(out), "checker:8", "--out", str(root / "c.npy")]) == 0
        # a 64x128 (rows x cols) image: the default crop keeps its centre 64x64 unscaled
        wide = natural_background(64, 128, seed=3)
        write_image(root / "wide.png", wide, "png16")
        capsys.readouterr()
        argv = ["composite", str(out), str(root / "wide.png"), "--out", str(root / "w.npy")]
        assert main([*argv, "--quiet"]) == 0
        assert "centre-cropped from 128x64 to 64x64" in capsys.readouterr().out
        centre = read_image(root / "wide.png")[:, 32:96]
        torch.testing.assert_close(
            torch.from_numpy(np.load(root / "w.npy")), m.composite(centre), atol=1e-6, rtol=0
        )
        assert main([*argv, "--quiet", "--overwrite", "--fit", "pad"]) == 0
        assert "padded with black to 64x64" in capsys.readouterr().out
        assert main([*argv, "--quiet", "--overwrite", "--fit", "stretch"]) == 0
        assert "stretched from 128x64 to 64x64" in capsys.readouterr().out

    def test_composite_unknown_background(self, matte_path, tmp_path, capsys):
        argv = ["composite", str(matte_path), "BACKGROUND.png", "--out", str(tmp_path / "o.png")]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "expected an image file or a name (natural[:SEED]" in err and "\n" not in err
        assert not (tmp_path / "o.png").exists()

    def test_composite_bad_matte(self, tmp_path, capsys):
        (tmp_path / "junk.npz").write_bytes(b"not a zip")
        write_image(tmp_path / "bg.png", np.zeros((4, 4, 3), np.float32), "png8")
        rc = main(
            [
                "composite",
                str(tmp_path / "junk.npz"),
                str(tmp_path / "bg.png"),
                "--out",
                str(tmp_path / "o.png"),
            ]
        )
        assert rc == 2 and "not a torchrecon matte" in capsys.readouterr().err


class TestMatteSettings:
    """``matte --config/--set`` and the flags resolve to one MattingConfig, written with the
    matte; wrong settings are refused in one line naming the field and where it came from."""

    def test_config_file_set_and_flags(self, captured, tmp_path, capsys):
        _, _, cap = captured
        cfg = tmp_path / "matting.yaml"
        cfg.write_text("width: 4\nresidual_factor: 7\nrefit: false\n")
        out = tmp_path / "m.npz"
        argv = ["matte", str(cap), "--out", str(out), "--config", str(cfg), "--quiet"]
        assert main([*argv, "--set", "residual_floor=0.02", "--groups", "1"]) == 0
        resolved = json.loads((tmp_path / "m.settings.json").read_text())["settings"]["config"]
        want = MattingConfig(width=4, groups=1, residual_factor=7.0, residual_floor=0.02)
        assert MattingConfig.from_dict(resolved) == want.replace(refit=False)
        m = Matte.load(out)
        assert m.meta["width"] == 4 and m.meta["groups"] == 1 and m.meta["reference_refit"] == 0

    def test_typos_name_the_field_and_the_source(self, captured, tmp_path, capsys):
        _, _, cap = captured
        cfg = tmp_path / "matting.yaml"
        cfg.write_text("widht: 4\n")
        base = ["matte", str(cap), "--out", str(tmp_path / "m.npz"), "--quiet"]
        assert main([*base, "--config", str(cfg)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"{cfg}: unknown field 'widht'" in err
        assert main([*base, "--set", "residual_factr=3"]) == 2
        assert "--set: unknown field 'residual_factr'" in capsys.readouterr().err
        assert main([*base, "--set", "dark_threshold=-1"]) == 2
        assert "field 'dark_threshold': expected >= 0, found -1" in capsys.readouterr().err
        assert not (tmp_path / "m.npz").exists()

    @pytest.mark.parametrize("flag", ["--threads", "--width", "--chunk"])
    def test_non_positive_counts_are_refused(self, captured, tmp_path, capsys, flag):
        _, _, cap = captured
        with pytest.raises(SystemExit) as info:
            main(["matte", str(cap), "--out", str(tmp_path / "m.npz"), flag, "-2"])
        err = capsys.readouterr().err
        assert info.value.code == 2 and "Traceback" not in err
        assert f"argument {flag}: expected a positive integer, found -2" in err

    def test_typo_in_the_plan_is_refused(self, captured, capsys, tmp_path):
        def typo(man, _):
            man["patterns"]["seeed"] = man["patterns"].pop("seed")

        rc, err = _matte_error(_edited_copy(captured[2], tmp_path / "cap", typo), tmp_path, capsys)
        assert rc == 2 and len(err.splitlines()) == 1
        assert "capture.json: patterns: unknown field 'seeed'" in err

    def test_typo_in_a_pattern_field_is_named(self, captured, capsys, tmp_path):
        def typo(man, _):
            man["frames"][5]["pattern"]["tt"] = man["frames"][5]["pattern"].pop("t")

        rc, err = _matte_error(_edited_copy(captured[2], tmp_path / "cap", typo), tmp_path, capsys)
        assert rc == 2 and len(err.splitlines()) == 1
        assert "pattern: unknown field 'tt' (expected one of: kind, t)" in err
        assert "missing" not in err


def test_solve_progress_starts_after_loading():
    """The bar's clock restarts when the solve's total is set: loading does not enter its ETA."""
    import io
    import time

    from tqdm.auto import tqdm

    from torchrecon.cli.matte import SolveProgress

    bar = tqdm(desc="matte: loading frames", file=io.StringIO(), mininterval=0)
    time.sleep(0.5)  # the loading
    progress = SolveProgress(bar, "matte: solving")
    progress.total = 1000
    progress.update(100)
    state = bar.format_dict
    assert state["total"] == 1000 and state["n"] == 100 and bar.desc == "matte: solving"
    assert state["elapsed"] < 0.4
    progress.update(900)
    assert bar.desc == "matte: solving done; flags and refit of F, rho"
    bar.close()
