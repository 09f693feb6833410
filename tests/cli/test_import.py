"""``torchrecon import``: photographs (here the virtual lab's, as 16-bit linear PNGs under
another naming) into a capture that ``matte`` solves exactly as the simulated capture; every bad
folder is one line and writes nothing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.matting.conftest import TINY_SCENE
from torchrecon.capture.format import Capture, CaptureManifest
from torchrecon.cli import main
from torchrecon.devices.photo_import import list_photos, natural_key
from torchrecon.fileio import read_image, write_image
from torchrecon.matting.matte import FLAG_SATURATED, Matte

Q = ["--quiet"]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A 40-image plan of the tiny sphere scene, its simulated capture, and the capture's frames
    as a folder of photographs ``IMG_1.png`` .. ``IMG_40.png`` (natural order = frame order)."""
    root = tmp_path_factory.mktemp("import")
    scene = root / "tiny.yaml"
    scene.write_text(TINY_SCENE)
    plan, cap, photos = root / "plan", root / "cap", root / "photos"
    assert main(["patterns", "--rig", str(scene), "--images", "40", "--out", str(plan), *Q]) == 0
    assert main(["simulate", str(scene), "--patterns", str(plan), "--out", str(cap), *Q]) == 0
    photos.mkdir()
    for k, f in enumerate(CaptureManifest.load(cap).frames):
        shutil.copyfile(cap / f.file, photos / f"IMG_{k + 1}.png")
    return {"root": root, "scene": scene, "plan": plan, "cap": cap, "photos": photos}


def _import(photos: Path, plan: Path, out: Path, *extra: str, quiet: bool = True) -> int:
    """``torchrecon import PHOTOS --plan PLAN --out OUT EXTRA...`` (``--quiet`` unless not
    ``quiet``): its exit code."""
    return main(
        ["import", str(photos), "--plan", str(plan), "--out", str(out), *extra, *(Q * quiet)]
    )


@pytest.fixture(scope="module")
def imported(lab):
    out = lab["root"] / "imported"
    assert _import(lab["photos"], lab["plan"], out) == 0
    return out


def _photo_copy(lab, dst: Path, edit=None) -> Path:
    shutil.copytree(lab["photos"], dst)
    if edit is not None:
        edit(dst)
    return dst


def _import_error(lab, photos: Path, tmp_path: Path, capsys, *extra) -> str:
    out = tmp_path / "out"
    rc = _import(photos, lab["plan"], out, *extra)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert not out.exists() or not any(out.iterdir())  # nothing half-written
    return err


class TestNaming:
    def test_natural_sort(self, tmp_path):
        for n in [
            "IMG_10.png",
            "IMG_9.png",
            "img_1.PNG",
            ".hidden.png",
            "notes.txt",
            "IMG_100.tif",
        ]:
            (tmp_path / n).write_bytes(b"")
        assert [p.name for p in list_photos(tmp_path)] == [
            "img_1.PNG", "IMG_9.png", "IMG_10.png", "IMG_100.tif"
        ]  # fmt: skip
        assert natural_key("a2b") < natural_key("a10b")


class TestImportThenMatte:
    def test_frames_copied_and_manifest(self, lab, imported):
        man, sim = CaptureManifest.load(imported), CaptureManifest.load(lab["cap"])
        assert man.source == "import" and man.encoding == "png16" and man.patterns == sim.patterns
        assert [f.pattern for f in man.frames] == [f.pattern for f in sim.frames]
        for a, b in zip(man.frames, sim.frames):
            assert (imported / a.file).read_bytes() == (lab["cap"] / b.file).read_bytes()
        info = man.extra["import"]
        assert info["matched_by"] == "order" and info["bit_depth"] == "16" and info["copied"]
        assert info["photo_files"][:3] == ["IMG_1.png", "IMG_2.png", "IMG_3.png"]
        doc = json.loads((imported / "settings.json").read_text())
        assert doc["command"] == "import" and doc["settings"]["config"]["response"] == "linear"

    def test_matte_of_the_import_equals_the_matte_of_the_capture(self, lab, imported, tmp_path):
        for src, name in ((lab["cap"], "a.npz"), (imported, "b.npz")):
            assert main(["matte", str(src), "--out", str(tmp_path / name), *Q]) == 0
        a, b = Matte.load(tmp_path / "a.npz"), Matte.load(tmp_path / "b.npz")
        for key in ("F", "rho", "row_idx", "row_w", "col_idx", "col_w", "flags", "residual"):
            assert torch.equal(getattr(a, key), getattr(b, key)), key
        assert a.summary() == b.summary() and a.summary()["solved"] > 0.9 * a.summary()["pixels"]

    def test_by_name_in_any_listing_order(self, lab, tmp_path):
        photos = tmp_path / "named"
        photos.mkdir()
        man = CaptureManifest.load(lab["cap"])
        for f in man.frames:  # upper-case names, with IMG_-style sorting no help: names decide
            shutil.copyfile(lab["cap"] / f.file, photos / f"{Path(f.file).stem.upper()}.png")
        out = tmp_path / "cap"
        assert _import(photos, lab["plan"], out) == 0
        got = CaptureManifest.load(out)
        assert got.extra["import"]["matched_by"] == "name"
        assert torch.equal(Capture.open(out).frames(), Capture.open(lab["cap"]).frames())

    def test_srgb_jpeg_style_8bit_photographs(self, lab, tmp_path):
        """8-bit sRGB photographs are decoded to linear light and stored as 16-bit PNGs."""
        photos = tmp_path / "srgb"
        photos.mkdir()
        for p in list_photos(lab["photos"]):
            lin = read_image(p)
            srgb = torch.where(lin <= 0.0031308, lin * 12.92, 1.055 * lin ** (1 / 2.4) - 0.055)
            write_image(photos / p.name, srgb, "png8")
        out = tmp_path / "cap"
        assert _import(photos, lab["plan"], out, "--response", "srgb") == 0
        man = CaptureManifest.load(out)
        assert man.encoding == "png16" and man.extra["import"]["bit_depth"] == "8"
        a, b = Capture.open(out).frame(1), Capture.open(lab["cap"]).frame(1)
        # 8-bit sRGB quantisation: half a code step times the decoding curve's steepest slope
        # (2.4 / 1.055, at full scale)
        assert float((a - b).abs().max()) <= 0.5 / 255 * 2.4 / 1.055 + 1e-6

    def test_saturated_pixels_counted_and_flagged(self, lab, tmp_path, capsys):
        def clip_some(d: Path) -> None:
            img = read_image(d / "IMG_2.png")  # the white frame
            img[:4] = 1.0  # 4 of 36 rows clipped: 11 % of the pixels
            write_image(d / "IMG_2.png", img, "png16")

        photos = _photo_copy(lab, tmp_path / "sat", clip_some)
        out = tmp_path / "cap"
        assert _import(photos, lab["plan"], out, quiet=False) == 0
        text = capsys.readouterr().out
        assert "IMG_2.png (frame 1 (white)): 11.1% of pixels saturated" in text
        assert CaptureManifest.load(out).extra["import"]["saturated"] == {
            "1": pytest.approx(4 / 36)
        }
        assert main(["matte", str(out), "--out", str(tmp_path / "m.npz"), *Q]) == 0
        m = Matte.load(tmp_path / "m.npz")
        sat = (m.flags & FLAG_SATURATED).bool().any(-1)
        assert bool(sat[:4].all()) and not bool(sat[4:].any())


class TestBadFolders:
    def test_count(self, lab, tmp_path, capsys):
        photos = _photo_copy(lab, tmp_path / "p", lambda d: (d / "IMG_40.png").unlink())
        err = _import_error(lab, photos, tmp_path, capsys)
        assert "expected 40 photographs (one per frame of the plan" in err and "found 39" in err

    def test_black_and_white_swapped(self, lab, tmp_path, capsys):
        def swap(d: Path) -> None:
            (d / "IMG_1.png").rename(d / "tmp.png")
            (d / "IMG_2.png").rename(d / "IMG_1.png")
            (d / "tmp.png").rename(d / "IMG_2.png")

        err = _import_error(lab, _photo_copy(lab, tmp_path / "p", swap), tmp_path, capsys)
        assert "IMG_2.png (frame 1 (white)) should be the brightest photograph" in err
        assert "not in the plan's order" in err

    def test_shifted_by_one(self, lab, tmp_path, capsys):
        """The first photograph lost and an extra one at the end: the count is right, the order
        is not (black and white land on coded frames)."""

        def shift(d: Path) -> None:
            for k in range(1, 40):
                (d / f"IMG_{k + 1}.png").rename(d / f"IMG_{k}.png")
            shutil.copyfile(d / "IMG_39.png", d / "IMG_40.png")

        err = _import_error(lab, _photo_copy(lab, tmp_path / "p", shift), tmp_path, capsys)
        assert "not in the plan's order" in err

    def test_exposure_changed_midway(self, lab, tmp_path, capsys):
        def brighter(d: Path) -> None:
            img = read_image(d / "IMG_20.png")
            write_image(d / "IMG_20.png", (img * 2.2).clamp(0, 1), "png16")

        err = _import_error(lab, _photo_copy(lab, tmp_path / "p", brighter), tmp_path, capsys)
        assert err.startswith("torchrecon import: error: photos ")
        assert "IMG_20.png (frame 19 (row t=" in err and "exposure changed" in err

    def test_sizes_differ(self, lab, tmp_path, capsys):
        def crop(d: Path) -> None:
            write_image(d / "IMG_7.png", read_image(d / "IMG_7.png")[:30], "png16")

        err = _import_error(lab, _photo_copy(lab, tmp_path / "p", crop), tmp_path, capsys)
        assert "IMG_7.png is 48x30, IMG_1.png 48x36: one size for the whole capture" in err

    def test_bit_depths_differ(self, lab, tmp_path, capsys):
        def eight(d: Path) -> None:
            write_image(d / "IMG_5.png", read_image(d / "IMG_5.png"), "png8")

        err = _import_error(lab, _photo_copy(lab, tmp_path / "p", eight), tmp_path, capsys)
        assert "IMG_5.png has 8-bit pixels, IMG_1.png 16-bit: one bit depth" in err

    def test_not_the_calibrated_size(self, lab, tmp_path, capsys):
        photos = tmp_path / "p"
        photos.mkdir()
        for p in list_photos(lab["photos"]):
            write_image(photos / p.name, read_image(p)[:, :40], "png16")
        err = _import_error(lab, photos, tmp_path, capsys)
        assert "the photographs are 40x36, the calibrated camera 'cam0' is 48x36" in err

    def test_the_plans_monitor_images_instead_of_photographs(self, lab, tmp_path, capsys):
        plan = tmp_path / "plan_png"
        args = ["patterns", "--rig", str(lab["scene"]), "--images", "40", "--out", str(plan)]
        assert main([*args, "--write-images", *Q]) == 0
        err = _import_error(lab, plan / "monitor", tmp_path, capsys)
        assert "these are the plan's monitor images, not photographs of them" in err

    def test_mostly_clipped(self, lab, tmp_path, capsys):
        def overexpose(d: Path) -> None:
            write_image(d / "IMG_2.png", (read_image(d / "IMG_2.png") * 8).clamp(0, 1), "png16")

        err = _import_error(lab, _photo_copy(lab, tmp_path / "p", overexpose), tmp_path, capsys)
        assert "IMG_2.png (frame 1 (white)) is" in err and "% clipped" in err

    def test_names_with_a_frame_missing(self, lab, tmp_path, capsys):
        photos = tmp_path / "named"
        photos.mkdir()
        for f in CaptureManifest.load(lab["cap"]).frames[:-1]:
            shutil.copyfile(lab["cap"] / f.file, photos / Path(f.file).name)
        err = _import_error(lab, photos, tmp_path, capsys)
        assert "1 frames have no photograph (0039_col" in err

    def test_twelve_bit_data_warned(self, lab, tmp_path, capsys):
        def twelve(d: Path) -> None:
            import cv2

            for p in list_photos(d):
                raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                cv2.imwrite(str(p), (raw // 16).astype(np.uint16))

        photos = _photo_copy(lab, tmp_path / "p", twelve)
        out = tmp_path / "cap"
        assert _import(photos, lab["plan"], out) == 0
        assert "pass --white-level 4095" in capsys.readouterr().out
        out2 = tmp_path / "cap2"
        assert _import(photos, lab["plan"], out2, "--white-level", "4095") == 0
        a, b = Capture.open(out2).frame(1), Capture.open(lab["cap"]).frame(1)
        assert float((a - b).abs().max()) < 16 / 65535 + 1e-6  # 12 bits kept of 16


def test_reversed_folder(lab, tmp_path, capsys):
    def reverse(d: Path) -> None:
        for k in range(1, 41):
            (d / f"IMG_{k}.png").rename(d / f"tmp_{41 - k}.png")
        for k in range(1, 41):
            (d / f"tmp_{k}.png").rename(d / f"IMG_{k}.png")

    err = _import_error(lab, _photo_copy(lab, tmp_path / "p", reverse), tmp_path, capsys)
    assert "not in the plan's order" in err


def test_grey_ramp_out_of_order(lab, tmp_path, capsys):
    plan, cap, photos = tmp_path / "plan", tmp_path / "cap", tmp_path / "photos"
    args = ["patterns", "--rig", str(lab["scene"]), "--images", "24", "--gray", "3"]
    assert main([*args, "--out", str(plan), *Q]) == 0
    assert (
        main(["simulate", str(lab["scene"]), "--patterns", str(plan), "--out", str(cap), *Q]) == 0
    )
    photos.mkdir()
    files = [f.file for f in CaptureManifest.load(cap).frames]
    order = list(range(len(files)))
    order[2], order[4] = 4, 2  # grey 0.25 and grey 0.75 swapped
    for k, j in enumerate(order):
        shutil.copyfile(cap / files[j], photos / f"p{k:03d}.png")
    rc = _import(photos, plan, tmp_path / "o")
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "p003.png (grey 0.5) is no brighter than p002.png (grey 0.25)" in err, err
