"""TensorDataclass: fields discovered from the dataclass; .to, indexing, cat, stack, errors."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.tensor_dataclass import TensorDataclass


@dataclass
class Rays(TensorDataclass):
    origin: torch.Tensor  # (*, 3)
    valid: torch.Tensor  # (*,)
    index: torch.Tensor  # (*, K) long
    weight: torch.Tensor | None = None  # (*,)
    K: torch.Tensor | None = None  # (3, 3), not batched
    meta: dict = field(default_factory=dict)
    tag: int = 0

    _event_dims = {"origin": 1, "index": 1}
    _unbatched = ("K",)


@dataclass
class Outer(TensorDataclass):
    rays: Rays
    score: torch.Tensor  # (*,)


def _rays(n=5, k=2, weight=True, dtype=torch.float64):
    g = torch.Generator().manual_seed(n)
    return Rays(
        origin=torch.randn(n, 3, generator=g, dtype=dtype),
        valid=torch.arange(n) % 2 == 0,
        index=torch.arange(n * k).reshape(n, k),
        weight=torch.rand(n, generator=g, dtype=dtype) if weight else None,
        K=torch.eye(3, dtype=dtype),
        meta={"source": "test"},
        tag=7,
    )


class TestProperties:
    def test_shape_len_device_dtype(self):
        r = _rays()
        assert r.shape == torch.Size([5]) and len(r) == 5
        assert r.device == torch.device("cpu") and r.dtype == torch.float64

    def test_batch_shapes_must_agree(self):
        with pytest.raises(ShapeError, match=r"Rays\.valid: expected batch shape \(5,\)"):
            Rays(torch.zeros(5, 3), torch.zeros(4, dtype=torch.bool), torch.zeros(5, 2))

    def test_event_dims_need_the_dimensions(self):
        with pytest.raises(ShapeError, match="at least 1 dimensions"):
            Rays(torch.zeros(()), torch.zeros((), dtype=torch.bool), torch.zeros(()))

    def test_two_batch_dims(self):
        r = Rays(torch.zeros(2, 4, 3), torch.ones(2, 4, dtype=torch.bool), torch.zeros(2, 4, 1))
        assert r.shape == torch.Size([2, 4])
        assert r[1].shape == torch.Size([4]) and r[:, 1:3].shape == torch.Size([2, 2])


class TestTo:
    def test_dtype_only_for_floating_fields(self):
        r = _rays().to(dtype=torch.float32)
        assert r.origin.dtype == torch.float32 and r.weight.dtype == torch.float32
        assert r.K.dtype == torch.float32  # unbatched fields move too
        assert r.valid.dtype == torch.bool and r.index.dtype == torch.int64
        assert r.meta == {"source": "test"} and r.tag == 7

    def test_round_trip(self):
        r = _rays()
        back = r.to(dtype=torch.float32).to(dtype=torch.float64)
        assert torch.allclose(back.origin, r.origin, atol=1e-6)
        assert torch.equal(back.valid, r.valid) and torch.equal(back.index, r.index)

    def test_metadata_dict_is_copied(self):
        r = _rays()
        s = r.to(dtype=torch.float32)
        s.meta["x"] = 1
        assert "x" not in r.meta

    @pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
    def test_cuda_round_trip(self):
        r = _rays().to(device="cuda")
        assert r.origin.is_cuda and r.valid.is_cuda and r.K.is_cuda
        assert torch.equal(r.to(device="cpu").index, _rays().index)

    def test_detach(self):
        r = _rays()
        r = r.replace(origin=r.origin.clone().requires_grad_(True))
        assert not r.detach().origin.requires_grad


class TestIndexing:
    def test_int_slice_mask_index(self):
        r = _rays()
        one = r[2]
        assert one.shape == torch.Size([]) and one.origin.shape == (3,)
        assert torch.equal(one.index, r.index[2])
        sl = r[1:4]
        assert sl.shape == torch.Size([3]) and torch.equal(sl.origin, r.origin[1:4])
        m = r[r.valid]
        assert len(m) == 3 and bool(m.valid.all())
        ix = r[torch.tensor([4, 0])]
        assert torch.equal(ix.weight, r.weight[[4, 0]])
        assert torch.equal(ix.K, r.K) and ix.meta == r.meta and ix.tag == 7

    def test_none_stays_none(self):
        assert _rays(weight=False)[1:3].weight is None

    def test_nested(self):
        o = Outer(_rays(), torch.arange(5.0))
        sub = o[1:3]
        assert sub.shape == torch.Size([2]) and len(sub.rays) == 2
        assert Outer.cat([o, o]).shape == torch.Size([10])

    def test_nested_shapes_must_agree(self):
        with pytest.raises(ShapeError, match="Outer.score"):
            Outer(_rays(), torch.arange(4.0))


class TestCatStack:
    def test_cat_round_trip(self):
        r = _rays(6)
        parts = [r[:2], r[2:5], r[5:]]
        c = Rays.cat(parts)
        for name in ("origin", "valid", "index", "weight"):
            assert torch.equal(getattr(c, name), getattr(r, name))
        assert torch.equal(c.K, r.K) and c.tag == 7

    def test_cat_second_batch_dim(self):
        r = Rays(torch.zeros(2, 4, 3), torch.ones(2, 4, dtype=torch.bool), torch.zeros(2, 4, 1))
        assert Rays.cat([r, r], dim=1).shape == torch.Size([2, 8])
        assert Rays.cat([r, r], dim=-1).shape == torch.Size([2, 8])

    def test_stack(self):
        r = _rays(4)
        s = Rays.stack([r, r, r])
        assert s.shape == torch.Size([3, 4]) and s.origin.shape == (3, 4, 3)
        assert s.index.shape == (3, 4, 2)
        assert Rays.stack([r, r], dim=1).shape == torch.Size([4, 2])

    def test_cat_errors(self):
        r = _rays(4)
        with pytest.raises(ShapeError, match="at least one part"):
            Rays.cat([])
        with pytest.raises(ShapeError, match="None in some parts"):
            Rays.cat([r, _rays(3, weight=False)])
        with pytest.raises(ShapeError, match="'index': shapes do not fit"):
            Rays.cat([r, _rays(3, k=3)])
        other = r.replace(K=2 * r.K)
        with pytest.raises(ShapeError, match="'K' is not batched and differs"):
            Rays.cat([r, other])
        with pytest.raises(ShapeError, match="dim 1 outside"):
            Rays.cat([r, r], dim=1)
        with pytest.raises(ShapeError, match="expected Rays"):
            Rays.cat([r, Outer(r, torch.zeros(4))])

    def test_not_a_dataclass(self):
        class Plain(TensorDataclass):
            pass

        with pytest.raises(TypeError, match="@dataclass"):
            _ = Plain().shape
