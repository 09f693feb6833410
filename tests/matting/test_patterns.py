"""Pattern family and capture plan: known answers, determinism, JSON round trip, bad input."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import FormatError
from torchrecon.matting.patterns import LineCode, emitted, to_display
from torchrecon.matting.plan import CapturePlan, make_plan


class TestLineCode:
    def test_frequency_and_region_layout(self):
        code = LineCode(10, regions=3)
        assert code.lines_per_region == 4
        assert code.period == 9
        assert code.frequency().tolist() == [1, 2, 3, 4, 1, 2, 3, 4, 1, 2]
        assert code.region().tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2]
        ph = code.phase()
        assert torch.allclose(ph[4], torch.tensor(2 * math.pi / 3, dtype=torch.float64))

    def test_line_of_inverts_frequency_region(self):
        code = LineCode(10, regions=3)
        lines = code.line_of(code.frequency(), code.region())
        assert lines.tolist() == list(range(10))
        # frequency 3 in region 2 would be line 10: outside the monitor
        assert code.line_of(torch.tensor([3]), torch.tensor([2])).item() == -1

    def test_values_are_the_cosine_pattern(self):
        code = LineCode(8, regions=2, xi=0.4)
        t = torch.tensor([0, 3, 7])
        v = code.values(t, torch.float64)
        f = code.frequency().double()
        ph = code.phase()
        ref = 0.4 * (torch.cos(2 * math.pi * f[None] * t[:, None].double() / code.period + ph) + 1)
        assert torch.allclose(v, ref, atol=1e-12)
        assert float(v.min()) >= 0.0 and float(v.max()) <= 0.8 + 1e-12

    def test_atoms_orthogonal_over_a_full_period(self):
        code = LineCode(12, regions=4)
        a = code.atoms(torch.arange(code.period), torch.float64)
        g = a.T @ a
        # distinct frequencies are orthogonal; phases pi/2 apart too; pi apart are opposite
        n2 = code.period / 2
        assert torch.allclose(g.diagonal(), torch.full((12,), n2, dtype=torch.float64))
        f = code.frequency()
        reg = code.region()
        for i in range(12):
            for j in range(12):
                if i == j:
                    continue
                expect = n2 * math.cos(math.pi / 2 * int(reg[i] - reg[j])) if f[i] == f[j] else 0.0
                assert abs(float(g[i, j]) - expect) < 1e-9

    @pytest.mark.parametrize(
        "kw, msg",
        [
            ({"n": 0}, "n >= 1"),
            ({"n": 8, "regions": 9}, "regions"),
            ({"n": 8, "xi": 0.7}, "xi"),
            ({"n": 8, "regions": 2, "period": 8}, "period > 2"),
        ],
    )
    def test_bad_parameters(self, kw, msg):
        with pytest.raises(FormatError, match=msg):
            LineCode(**kw)


class TestDisplay:
    def test_precompensation_inverts_gamma(self):
        lin = torch.linspace(0, 1, 101, dtype=torch.float64)
        v = to_display(lin, 2.2, bits=None)
        assert torch.allclose(emitted(v, 2.2), lin, atol=1e-12)

    def test_8bit_quantisation_error_bound(self):
        lin = torch.linspace(0, 1, 1001, dtype=torch.float64)
        v = to_display(lin, 2.2, bits=8)
        assert torch.allclose(v * 255, torch.round(v * 255))
        # |d emitted / d value| <= gamma, half a step of quantisation
        assert float((emitted(v, 2.2) - lin).abs().max()) <= 2.2 * 0.5 / 255 + 1e-12


class TestPlan:
    def test_counts_and_cost(self):
        plan = make_plan(64, 48, 41, regions=4, seed=3, n_gray=3)
        assert plan.n_images == 41
        assert plan.omega_row.numel() == 18 and plan.omega_col.numel() == 18
        assert [f["kind"] for f in plan.frames[:5]] == ["black", "white", "gray", "gray", "gray"]
        assert plan.measurement_cost == pytest.approx(41 / (64 + 48))

    def test_same_seed_same_plan_other_seed_other_plan(self):
        a = make_plan(256, 256, 60, seed=11)
        b = make_plan(256, 256, 60, seed=11)
        c = make_plan(256, 256, 60, seed=12)
        assert torch.equal(a.omega_row, b.omega_row) and torch.equal(a.omega_col, b.omega_col)
        assert not torch.equal(a.omega_row, c.omega_row)
        assert a.frames == b.frames

    def test_omega_is_a_subset_without_repeats(self):
        plan = make_plan(256, 256, 100, seed=1)
        for om, code in ((plan.omega_row, plan.row), (plan.omega_col, plan.col)):
            assert om.unique().numel() == om.numel()
            assert int(om.min()) >= 0 and int(om.max()) < code.period

    def test_full_plan_has_every_frame(self):
        plan = make_plan(32, 16, full=True, regions=2)
        assert plan.omega_row.tolist() == list(range(plan.row.period))
        assert plan.omega_col.tolist() == list(range(plan.col.period))
        assert plan.seed is None

    def test_json_round_trip(self):
        plan = make_plan(128, 64, 50, regions=4, seed=5, n_gray=2)
        back = CapturePlan.from_json(plan.to_json())
        assert torch.equal(back.omega_row, plan.omega_row)
        assert back.row == plan.row and back.col == plan.col
        assert back.frames == plan.frames and back.gray_levels == plan.gray_levels

    def test_display_images(self):
        plan = make_plan(16, 8, 10, regions=2, seed=0)
        row = plan.frames[2]
        img = plan.display_image(row, 2.2, bits=None)
        assert img.shape == (16, 8, 3)
        lin = plan.row.values(torch.tensor([row["t"]]), torch.float32)[0]
        assert torch.allclose(emitted(img[:, 3, 0], 2.2), lin, atol=1e-5)
        assert bool((img == img[:, :1]).all())  # constant along each row
        assert float(plan.display_image({"kind": "white"}, 2.2).min()) == 1.0

    def test_unknown_scheme_and_version(self):
        d = make_plan(16, 16, 10).to_json()
        with pytest.raises(
            FormatError, match="patterns: expected scheme 'frequency-phase', found 'gray-code'"
        ):
            CapturePlan.from_json({**d, "scheme": "gray-code"})
        with pytest.raises(FormatError, match="patterns: expected plan version 1, found 7"):
            CapturePlan.from_json({**d, "version": 7})
        with pytest.raises(FormatError, match="omega_row"):
            CapturePlan.from_json({**d, "omega_row": [0, 0]})

    def test_too_few_or_too_many_images(self):
        with pytest.raises(FormatError, match="n_images >= 4"):
            make_plan(16, 16, 3)
        with pytest.raises(FormatError, match="full period has only"):
            make_plan(16, 16, 100, regions=4)
