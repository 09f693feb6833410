"""Frames kept as their stored 8- / 16-bit integers (the memory of ``torchrecon matte``): the
matte is bit-identical to the one from the float32 frames."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.matting.test_matte import render  # the frames of a plan on the line tracer
from torchrecon.capture.format import Capture
from torchrecon.cli import main
from torchrecon.errors import ShapeError
from torchrecon.fileio import read_image, write_image
from torchrecon.matting.config import MattingConfig
from torchrecon.matting.matte import (
    _load_stack,
    extract_matte,
    extract_matte_from_frames,
    sort_capture_frames,
)
from torchrecon.matting.plan import CapturePlan, make_plan

FIELDS = ("F", "rho", "row_idx", "row_w", "col_idx", "col_w", "valid", "flags", "residual")


def assert_same_matte(a, b) -> None:
    for name in FIELDS + ("row_len", "col_len"):
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype and torch.equal(x, y), name
    for key in ("residual_limit", "spread_refit", "reference_refit"):
        assert a.meta[key] == b.meta[key], key


def quantised(frames: torch.Tensor, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Stored integers of ``frames`` and the float32 frames ``read_image`` gives for them."""
    top = 255 if dtype == torch.uint8 else 65535
    q = (
        (frames.clamp(0, 1) * top)
        .round()
        .to(torch.int32)
        .numpy()
        .astype(np.uint8 if top == 255 else np.uint16)
    )
    return torch.from_numpy(q), torch.from_numpy(q.astype(np.float32) / float(top))


class TestStoredFrames:
    @pytest.mark.parametrize(
        "dtype,solver,full",
        [(torch.uint16, "cs", False), (torch.uint8, "cs", False), (torch.uint16, "dft", True)],
    )
    def test_bit_identical_to_float_frames(self, tiny_trace, dtype, solver, full):
        plan = make_plan(64, 64, full=True, regions=4) if full else make_plan(64, 64, 40, seed=0)
        black, white, rows, cols = render(tiny_trace, plan, 0.005, 0)
        rq, rf = quantised(rows, dtype)
        cq, cf = quantised(cols, dtype)
        cfg = MattingConfig(solver=solver, chunk=1500)  # several chunks
        ref = extract_matte_from_frames(black, white, rf, cf, plan, cfg)
        got = extract_matte_from_frames(black, white, rq, cq, plan, cfg)
        assert_same_matte(got, ref)
        if solver == "cs":  # the spread pass and the refit of F, rho took part
            assert ref.meta["spread_refit"] > 0 and ref.meta["reference_refit"] > 0

    def test_saturation_seen_in_stored_values(self):
        plan = make_plan(32, 32, 24, regions=2, seed=1)
        h, w, c = 3, 4, 3
        rows = torch.full((plan.omega_row.numel(), h, w, c), 30000, dtype=torch.uint16)
        cols = torch.full((plan.omega_col.numel(), h, w, c), 30000, dtype=torch.uint16)
        cols[5, 1, 2, 0] = 65535  # clipped in one frame
        black, white = torch.zeros(h, w, c), torch.full((h, w, c), 0.9)
        m = extract_matte_from_frames(black, white, rows, cols, plan)
        assert m.summary()["saturated"] == 1 and bool(m.flags[1, 2, 0] & 2)

    def test_other_integer_types_are_refused(self):
        plan = make_plan(32, 32, 24)
        f = torch.zeros(4, 5, 3)
        rows = torch.zeros(plan.omega_row.numel(), 4, 5, 3, dtype=torch.int32)
        cols = torch.zeros(plan.omega_col.numel(), 4, 5, 3)
        with pytest.raises(ShapeError, match="row_frames: expected float frames or stored"):
            extract_matte_from_frames(f, f, rows, cols, plan)


@pytest.fixture(scope="module")
def capture_dir(tiny_scene_path, tmp_path_factory):
    root = tmp_path_factory.mktemp("stored")
    plan, cap = root / "plan", root / "cap"
    args = ["patterns", "--rig", str(tiny_scene_path), "--images", "40", "--out", str(plan),
            "--quiet"]  # fmt: skip
    assert main(args) == 0
    args = ["simulate", str(tiny_scene_path), "--patterns", str(plan), "--out", str(cap), "--quiet"]
    assert main(args) == 0
    return cap


def float_reference(cap: Capture, cfg: MattingConfig):
    """The matte from every frame read as float32 (what ``extract_matte`` did before)."""
    plan = CapturePlan.from_json(cap.manifest.patterns)
    pos = sort_capture_frames(cap.manifest, plan)
    black, white = cap.frame(pos["black"]), cap.frame(pos["white"])
    rows, cols = cap.frames(pos["row"]), cap.frames(pos["col"])
    return extract_matte_from_frames(black, white, rows, cols, plan, cfg, gamma=2.2)


class TestCaptureStack:
    def test_16_bit_capture_is_stacked_as_uint16(self, capture_dir):
        cap = Capture.open(capture_dir)
        plan = CapturePlan.from_json(cap.manifest.patterns)
        pos = sort_capture_frames(cap.manifest, plan)
        like = cap.frame(pos["black"])
        stack = _load_stack(cap, pos["row"], like)
        assert stack.dtype == torch.uint16 and stack.shape == (len(pos["row"]), *like.shape)
        assert torch.equal(stack.to(torch.float32) / 65535.0, cap.frames(pos["row"]))

    def test_capture_matte_bit_identical(self, capture_dir):
        cap = Capture.open(capture_dir)
        cfg = MattingConfig(chunk=2000)
        assert_same_matte(extract_matte(cap, cfg), float_reference(cap, cfg))

    def test_mixed_bit_depths_fall_back_to_float(self, capture_dir, tmp_path):
        import shutil

        dst = tmp_path / "cap"
        shutil.copytree(capture_dir, dst)
        cap = Capture.open(dst)
        plan = CapturePlan.from_json(cap.manifest.patterns)
        pos = sort_capture_frames(cap.manifest, plan)
        rec = cap.manifest.frames[pos["row"][3]]
        path = cap.frame_path(rec)
        write_image(path, read_image(path), "png8")  # one 8-bit frame among 16-bit ones
        assert cap.frame(pos["row"][3], stored=True).dtype == torch.uint8
        stack = _load_stack(cap, pos["row"], cap.frame(pos["black"]))
        assert stack.dtype == torch.float32
        cfg = MattingConfig()
        assert_same_matte(extract_matte(cap, cfg), float_reference(cap, cfg))
