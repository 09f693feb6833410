"""The full-model presets in configs/fullmodel/ and tools/bench_fullmodel.py's --config: the
preset is the combined setting's flags, and the benchmark's own defaults give way to it."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from tests.fullmodel.test_bench_unseen import _bench
from torchrecon.config import load_yaml_mapping
from torchrecon.fullmodel.pipeline import FullModelSettings

ROOT = Path(__file__).resolve().parents[2]
COMBINED = ROOT / "configs" / "fullmodel" / "combined.yaml"
DENOISE = ROOT / "configs" / "fullmodel" / "combined_denoise.yaml"
CLIP = ROOT / "configs" / "fullmodel" / "combined_denoise_clip.yaml"


def _combined_by_flags() -> dict:
    """The combined setting as the benchmark's flags set it (docs/fullmodel.md)."""
    d = FullModelSettings(resolution=128).to_dict()
    d["pairs"].update(
        n_pairs=2, extra_pairs=4, extra_rejected_ratio=3.0, extra_rejected_excess=0.21,
        ior_agree=0.03,
    )  # fmt: skip
    d["consolidate"]["line_recentre"] = 3
    d.update(outer_iters=1, unseen_hull=1.0, unseen_hull_max_move=1.0, unseen_hull_move_depth=2.5)
    return d


def test_the_combined_preset_is_the_combined_flags():
    # the file read as the CLI reads it (a mapping over the defaults); the denoise gate is the
    # preset's own addition, everything else the flags' route, field for field
    got = FullModelSettings.from_dict(load_yaml_mapping(COMBINED), str(COMBINED)).to_dict()
    want = _combined_by_flags()
    want["denoise"] = got["denoise"]
    assert got == FullModelSettings.from_dict(want, "flags").to_dict()


def test_the_denoise_preset_is_the_combined_one_and_the_gate():
    # the same fields as combined.yaml but for the denoise section, which turns the gate on
    comb = FullModelSettings.from_dict(load_yaml_mapping(COMBINED), str(COMBINED)).to_dict()
    den = FullModelSettings.from_dict(load_yaml_mapping(DENOISE), str(DENOISE)).to_dict()
    assert den["denoise"]["noise_min"] is not None and comb["denoise"]["noise_min"] is None
    assert {k: v for k, v in den.items() if k != "denoise"} == {
        k: v for k, v in comb.items() if k != "denoise"
    }


def test_the_clip_preset_is_the_denoise_one_and_the_hull_clip():
    # the same fields as combined_denoise.yaml but for the hull clip, which it turns on
    den = FullModelSettings.from_dict(load_yaml_mapping(DENOISE), str(DENOISE)).to_dict()
    clip = FullModelSettings.from_dict(load_yaml_mapping(CLIP), str(CLIP)).to_dict()
    assert den["denoise"]["hull_clip"] is None and clip["denoise"]["hull_clip"] == 0.5
    clip["denoise"]["hull_clip"] = None
    assert clip == den


def test_the_benchmark_takes_the_preset_and_a_flag_given_on_top():
    bench = _bench()
    args = argparse.Namespace(resolution=128, config=str(COMBINED), given=set())
    d = bench.base_settings(args)
    assert d["pairs"]["n_pairs"] == 2 and d["outer_iters"] == 1
    assert not bench._flag(args, "pairs") and not bench._flag(args, "rounds")
    args.given = {"rounds"}
    assert bench._flag(args, "rounds")  # a flag given still lays its value on top
    assert bench._flag(argparse.Namespace(config=None), "pairs")  # no preset: every flag acts
    args.config = str(ROOT / "no_such_preset.yaml")
    with pytest.raises(SystemExit) as e:
        bench.base_settings(args)
    assert "--config" in str(e.value) and "\n" not in str(e.value)


def test_a_flag_given_at_its_default_still_counts():
    # --extra-pairs 0 is the benchmark's default, but given beside a preset of 4 extra pairs
    # it must act; the flags not given take the benchmark's defaults and leave the preset's
    bench = _bench()
    args = argparse.Namespace(pairs=None, stride=None, extra_pairs=0, rounds=2, mesh=None)
    bench.given_and_defaults(args)
    assert args.given == {"extra_pairs", "rounds"}
    assert (args.stride, args.extra_pairs, args.rounds, args.mesh) == (1, 0, 2, "implicit")
    args = argparse.Namespace(pairs=2, stride=None, extra_pairs=None, rounds=None, mesh=None)
    bench.given_and_defaults(args)
    assert args.given == {"pairs"} and args.pairs == 2
