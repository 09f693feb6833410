"""The op test base itself: each helper fails on the bug it is meant to catch."""

from __future__ import annotations

import pytest
import torch
from torch.autograd.gradcheck import GradcheckError

from tests.op_testing import (
    OpTester,
    assert_batch_invariant,
    assert_close,
    assert_follows,
    gradcheck,
    tensors_of,
)


def test_tensors_of_walks_nested_outputs():
    from dataclasses import dataclass

    @dataclass
    class R:
        a: torch.Tensor
        b: tuple

    out = R(torch.zeros(1), (torch.ones(2), {"k": torch.zeros(3)}, 4))
    assert [n for n, _ in tensors_of(out)] == ["out.a", "out.b[0]", "out.b[1]['k']"]


def test_assert_follows_catches_a_hard_coded_dtype():
    assert_follows(
        (torch.zeros(2, dtype=torch.float64), torch.zeros(2, dtype=torch.bool)),
        "cpu",
        torch.float64,
    )
    with pytest.raises(AssertionError, match=r"out\[1\]: dtype torch.float32"):
        assert_follows((torch.zeros(2, dtype=torch.float64), torch.zeros(2)), "cpu", torch.float64)
    with pytest.raises(AssertionError, match="no tensor"):
        assert_follows((1.0, "x"), "cpu", torch.float32)


def test_assert_close_uses_dtype_tolerances_and_exact_integers():
    x = torch.tensor([1.0, 2.0])
    assert_close(x, x + 1e-7)
    with pytest.raises(AssertionError):
        assert_close(x, x + 1e-3)
    with pytest.raises(AssertionError):
        assert_close(torch.tensor([1, 2]), torch.tensor([1, 3]))


def test_batch_invariance_catches_cross_item_mixing():
    x = torch.randn(4, 3, generator=torch.Generator().manual_seed(0))
    assert_batch_invariant(lambda a: a * 2.0, (x,), (0,))
    with pytest.raises(AssertionError, match="batch item"):
        assert_batch_invariant(lambda a: a - a.mean(0), (x,), (0,))  # mixes the batch


def test_gradcheck_catches_a_wrong_backward():
    class Bad(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x):
            return x * x

        @staticmethod
        def backward(ctx, g):
            return g  # should be 2 x g

    x = torch.rand(3, dtype=torch.float64) + 0.5
    assert gradcheck(lambda a: (a * a, a > 0), [x])
    with pytest.raises(GradcheckError):
        gradcheck(Bad.apply, [x])


class TestOpTesterOnSquare(OpTester):
    """The base run on a trivial op, to show it needs nothing more than this."""

    batch_dims = (0,)
    differentiable = True

    def op(self, x):
        return x * x, x.argmax(-1)

    def inputs(self, batch, device, dtype):
        return (
            torch.rand(batch, 4, generator=self.generator(), dtype=torch.float64).to(device, dtype),
        )

    def expected_shapes(self, batch):
        return [(batch, 4), (batch,)]
