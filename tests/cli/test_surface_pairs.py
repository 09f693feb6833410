"""``torchrecon surface --pairs``: the pair list is parsed, resolved against a capture's view
angles, and refused in one line where a back view is not its front turned by 180 degrees."""

from __future__ import annotations

import argparse
import math

import pytest

from torchrecon.cli.surface import parse_pairs
from torchrecon.errors import FormatError, TorchreconError

ANGLES = [math.radians(a) for a in (0.0, 90.0, 180.0, 270.0)]


def test_pairs_by_angle_and_index():
    sel = parse_pairs("0:180deg, 90deg:270deg,1:3")
    assert sel.resolve(ANGLES, {0, 1, 2, 3}, "capture c") == [(0, 2), (1, 3), (1, 3)]


def test_all_pairs_every_front_below_half_a_turn():
    assert parse_pairs("all").resolve(ANGLES, {0, 1, 2, 3}, "capture c") == [(0, 2), (1, 3)]
    # view 3 has no mattes: only the pair 0:180
    assert parse_pairs("all").resolve(ANGLES, {0, 1, 2}, "capture c") == [(0, 2)]
    with pytest.raises(FormatError, match="no two views with mattes turned by 180"):
        parse_pairs("all").resolve(ANGLES, {0, 1}, "capture c")


def test_bad_pairs_are_one_line():
    with pytest.raises(FormatError, match=r"turned by 180 degrees .* found 90 degrees"):
        parse_pairs("0:90deg").resolve(ANGLES, {0, 1, 2, 3}, "capture c")
    with pytest.raises(FormatError, match="no mattes of view 2"):
        parse_pairs("0:2").resolve(ANGLES, {0, 1}, "capture c")
    with pytest.raises(TorchreconError, match="no view at 45deg"):
        parse_pairs("45deg:225deg").resolve(ANGLES, {0, 1, 2, 3}, "capture c")
    for text in ("0", "0:1:2", ":180deg", "0deg,180deg:0deg"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected"):
            parse_pairs(text)


def test_threads_default_one_and_restored(tmp_path):
    """``--threads`` defaults to 1 (measured faster for one pair); an in-process run, even one
    refused at once, leaves the caller's thread count as it was."""
    import torch

    from torchrecon.cli import build_parser, main

    args = build_parser().parse_args(["surface", str(tmp_path / "missing"), "--out", "o"])
    assert args.threads == 1
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rc = main(["surface", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
        assert rc == 2
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
