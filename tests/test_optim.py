"""The optimiser driver: staged Adam then L-BFGS on a quadratic with a known minimum, frozen
elements, the NaN guard, the history and the callback."""

from __future__ import annotations

import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.optim import Stage, StepRecord, minimize

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _quadratic(dtype=torch.float64, device="cpu"):
    """``E(x) = 1/2 (x - m)^T A (x - m)`` with ``A`` SPD and ill-conditioned, minimum at ``m``."""
    g = torch.Generator().manual_seed(0)
    Q, _ = torch.linalg.qr(torch.randn(6, 6, generator=g, dtype=torch.float64))
    A = (Q @ torch.diag(torch.logspace(0, 2, 6, dtype=torch.float64)) @ Q.T).to(device, dtype)
    m = torch.linspace(-1.0, 1.0, 6, dtype=dtype, device=device)
    x = torch.zeros(6, dtype=dtype, device=device, requires_grad=True)

    def energy():
        r = x - m
        E = 0.5 * r @ A @ r
        return E, {"norm": r.detach().norm()}

    return x, m, energy


class TestStages:
    @pytest.mark.parametrize("device", DEVICES)
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_adam_then_lbfgs_reach_the_minimum(self, device, dtype):
        x, m, energy = _quadratic(dtype, device)
        res = minimize(energy, [x], [Stage("adam", 200, lr=0.05, lr_decay=0.1), Stage("lbfgs", 20)])
        tol = 1e-4 if dtype == torch.float32 else 1e-8
        assert torch.allclose(x.detach(), m, atol=tol)
        assert res.iterations <= 220 and res.stopped[0] == "done"
        assert res.energy < 1e-6
        stages = [r.stage for r in res.history]
        assert stages[0] == "adam" and stages[-1] == "lbfgs"

    def test_adam_alone_gets_close_lbfgs_finishes(self):
        x, m, energy = _quadratic()
        minimize(energy, [x], [Stage("adam", 50, lr=0.05)])
        err_adam = float((x.detach() - m).norm())
        minimize(energy, [x], [Stage("lbfgs", 20)])
        assert float((x.detach() - m).norm()) < 1e-3 * err_adam

    def test_lr_decay_and_param_groups(self):
        x, _, energy = _quadratic()
        y = torch.zeros(2, dtype=torch.float64, requires_grad=True)
        lrs = []

        def e2():
            E, t = energy()
            return E + (y - 3.0).pow(2).sum(), t

        minimize(
            e2, [{"params": [x], "lr": 0.1}, {"params": [y], "lr": 0.5}],
            [Stage("adam", 10, lr_decay=0.01)], callback=lambda r: lrs.append(r.lr),
        )  # fmt: skip
        assert lrs[0] == pytest.approx(0.1) and lrs[-1] == pytest.approx(0.1 * 0.01 ** (9 / 10))

    def test_bad_stage(self):
        with pytest.raises(ShapeError, match="optimizer"):
            Stage("sgd", 3)
        with pytest.raises(ShapeError, match="iters"):
            Stage("adam", -1)


class TestMasks:
    @pytest.mark.parametrize("optimizer", ["adam", "lbfgs"])
    def test_frozen_elements_do_not_move(self, optimizer):
        x, m, energy = _quadratic()
        with torch.no_grad():
            x.fill_(0.25)
        mask = torch.tensor([True, False, True, True, False, True])
        minimize(energy, [x], [Stage(optimizer, 40, lr=0.05 if optimizer == "adam" else None)],
                 masks={x: mask})  # fmt: skip
        assert torch.equal(x.detach()[~mask], torch.full((2,), 0.25, dtype=torch.float64))
        assert bool((x.detach()[mask] != 0.25).all())

    def test_mask_shape_checked(self):
        x, _, energy = _quadratic()
        with pytest.raises(ShapeError, match="bool mask of shape"):
            minimize(energy, [x], [Stage("adam", 1)], masks={x: torch.ones(5, dtype=torch.bool)})


class TestNanGuard:
    def test_non_finite_energy_stops_the_stage_not_the_run(self):
        x, m, energy = _quadratic()
        calls = {"n": 0}

        def flaky():
            calls["n"] += 1
            E, t = energy()
            return (E * float("nan") if calls["n"] == 3 else E), t

        res = minimize(flaky, [x], [Stage("adam", 10, lr=0.01), Stage("adam", 5, lr=0.01)])
        assert res.stopped == ["non_finite", "done"]
        assert res.iterations == 2 + 5
        assert bool(torch.isfinite(x).all())

    def test_nan_gradient_entries_are_zeroed(self):
        x = torch.tensor([1.0, 2.0], dtype=torch.float64, requires_grad=True)

        def energy():
            # d/dx1 of sqrt(x1 - 2) at x1 = 2 is inf; the energy itself is finite
            return (x[0] - 3.0) ** 2 + torch.sqrt((x[1] - 2.0).clamp_min(0)) * 0.0, {}

        minimize(energy, [x], [Stage("adam", 5, lr=0.1)])
        assert float(x[1].detach()) == 2.0 and float(x[0].detach()) > 1.0


class TestHistoryAndCallback:
    def test_records(self):
        x, _, energy = _quadratic()
        seen: list[StepRecord] = []
        res = minimize(
            energy, [x], [Stage("adam", 7, lr=0.05), Stage("lbfgs", 4, name="polish")],
            callback=seen.append, record_every=3,
        )  # fmt: skip
        assert [r.iteration for r in seen] == list(range(11))
        assert [r.iteration for r in res.history] == [0, 3, 6, 9, 10]
        assert [r.stage_iteration for r in seen[6:9]] == [6, 0, 1]
        assert seen[7].stage == "polish" and seen[7].stage_index == 1
        assert set(seen[0].terms) == {"norm"} and isinstance(seen[0].terms["norm"], float)
        assert seen[-1].energy <= seen[0].energy
        assert seen[0].as_dict()["stage"] == "adam"

    def test_stage_start_hook(self):
        x, _, energy = _quadratic()
        starts = []
        minimize(energy, [x], [Stage("adam", 2), Stage("lbfgs", 0), Stage("lbfgs", 1)],
                 on_stage_start=lambda k, s: starts.append((k, s.optimizer)))  # fmt: skip
        assert starts == [(0, "adam"), (2, "lbfgs")]

    def test_stop_when_the_energy_stops_falling(self):
        x = torch.zeros(1, dtype=torch.float64, requires_grad=True)

        def flat():
            return (x * 0.0).sum() + 1.0, {}

        res = minimize(flat, [x], [Stage("adam", 100)], tol=1e-6, patience=4)
        assert res.stopped == ["converged"] and res.iterations == 5
        x2, _, energy = _quadratic()
        res2 = minimize(energy, [x2], [Stage("adam", 30, lr=0.01)], tol=1e-6, patience=4)
        assert res2.stopped == ["done"] and res2.iterations == 30

    def test_params_must_be_leaves_with_grad(self):
        with pytest.raises(ShapeError, match="leaf tensors"):
            minimize(lambda: (torch.zeros(()), {}), [torch.zeros(2)], [Stage("adam", 1)])
