"""tools/bench_fullmodel.py's --unseen-hull / --unseen-max-move / --unseen-move-depth: not given
leaves the pipeline's default, 0 is an explicit off, a value sets it, a negative one is one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.tool_loading import load_tool
from torchrecon.fullmodel.pipeline import FullModelSettings

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    return load_tool("bench_fullmodel")


def _apply(base: dict, over: dict) -> FullModelSettings:
    d = FullModelSettings().to_dict() | base
    d.update(over)
    return FullModelSettings.from_dict(d, "test")


def test_not_given_keeps_the_default():
    over = _bench().unseen_overrides(None, None, None)
    assert over == {}
    on = {"unseen_hull": 1.0, "unseen_hull_max_move": 1.0, "unseen_hull_move_depth": 2.5}
    s = _apply(on, over)  # a default with the hold on stays on
    assert (s.unseen_hull, s.unseen_hull_max_move, s.unseen_hull_move_depth) == (1.0, 1.0, 2.5)


def test_zero_is_off_even_where_the_default_is_on():
    over = _bench().unseen_overrides(0, 0, 0)
    assert over == {
        "unseen_hull": None,
        "unseen_hull_max_move": None,
        "unseen_hull_move_depth": None,
    }
    on = {"unseen_hull": 1.0, "unseen_hull_max_move": 1.0, "unseen_hull_move_depth": 2.5}
    s = _apply(on, over)
    assert (s.unseen_hull, s.unseen_hull_max_move, s.unseen_hull_move_depth) == (None, None, None)
    # the hold kept, only its move rule off
    s = _apply(on, _bench().unseen_overrides(None, 0, None))
    assert (s.unseen_hull, s.unseen_hull_max_move, s.unseen_hull_move_depth) == (1.0, None, 2.5)


def test_a_value_sets_it():
    over = _bench().unseen_overrides(1.5, 2, 3)
    s = _apply({}, over)
    assert (s.unseen_hull, s.unseen_hull_max_move, s.unseen_hull_move_depth) == (1.5, 2.0, 3.0)


@pytest.mark.parametrize(
    ("args", "flag"),
    [((-1, None, None), "--unseen-hull"), ((1, -0.5, None), "--unseen-max-move"),
     ((1, 1, float("nan")), "--unseen-move-depth")],
)  # fmt: skip
def test_a_bad_value_is_one_line(args, flag):
    with pytest.raises(SystemExit) as e:
        _bench().unseen_overrides(*args)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(flag) and "expected 0 (off)" in msg
