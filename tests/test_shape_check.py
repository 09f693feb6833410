"""Direct tests of the shape helpers: every token kind, ``*``, bound names, every message."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.shape_check import check_finite, check_same_device_dtype, check_shape


class TestCheckShape:
    def test_literals_and_names_bind(self):
        dims = check_shape(torch.zeros(2, 5, 7, 3), "B H W 3", "points")
        assert dims == {"B": 2, "H": 5, "W": 7}

    def test_empty_spec_is_a_scalar(self):
        assert check_shape(torch.tensor(1.0), "", "s") == {}
        with pytest.raises(ShapeError, match=r"^s: expected shape \(\), found \(1,\)$"):
            check_shape(torch.zeros(1), "", "s")

    def test_zero_sized_dims(self):
        assert check_shape(torch.zeros(0, 3), "N 3") == {"N": 0}

    def test_literal_mismatch_names_the_dim(self):
        msg = "points: expected shape (B H W 3), found (2, 5, 7, 4) (dim 3 is 4)"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_shape(torch.zeros(2, 5, 7, 4), "B H W 3", "points")

    def test_rank_mismatch(self):
        msg = "points: expected shape (B H W 3), found (5, 7, 3)"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_shape(torch.zeros(5, 7, 3), "B H W 3", "points")

    def test_repeated_name_must_agree_within_one_call(self):
        assert check_shape(torch.zeros(4, 4), "S S", "gram") == {"S": 4}
        msg = "gram: expected shape (P S S) with S=3, found (2, 3, 4)"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_shape(torch.zeros(2, 3, 4), "P S S", "gram")

    def test_names_bound_across_calls_with_dims(self):
        dims = check_shape(torch.zeros(6, 3), "N 3", "origins")
        out = check_shape(torch.zeros(6, 3), "N 3", "dirs", dims=dims)
        assert out is dims and dims == {"N": 6}
        msg = "dirs: expected shape (N 3) with N=6, found (5, 3)"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_shape(torch.zeros(5, 3), "N 3", "dirs", dims=dims)

    def test_dims_given_by_the_caller_and_updated_in_place(self):
        dims = {"M": 4}
        check_shape(torch.zeros(9, 4), "P M", "z", dims=dims)
        assert dims == {"M": 4, "P": 9}
        with pytest.raises(ShapeError, match=r"with M=4"):
            check_shape(torch.zeros(9, 5), "P M", "z", dims={"M": 4})

    def test_without_dims_calls_are_independent(self):
        check_shape(torch.zeros(6, 3), "N 3")
        assert check_shape(torch.zeros(5, 3), "N 3") == {"N": 5}

    @pytest.mark.parametrize("shape", [(3,), (1, 3), (2, 4, 5, 3)])
    def test_star_matches_any_leading_dims(self, shape):
        assert check_shape(torch.zeros(shape), "* 3", "v") == {}

    def test_star_binds_the_trailing_names(self):
        assert check_shape(torch.zeros(2, 3, 8, 9), "* H W", "img") == {"H": 8, "W": 9}

    def test_star_needs_enough_dims(self):
        msg = "img: expected shape (* H W 3), found (4, 3)"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_shape(torch.zeros(4, 3), "* H W 3", "img")

    def test_star_with_a_wrong_trailing_literal(self):
        with pytest.raises(ShapeError, match=r"\(dim 3 is 2\)"):
            check_shape(torch.zeros(5, 2), "* 3", "v")

    def test_star_only_first(self):
        with pytest.raises(ValueError, match=r"'\*' may only be the first token"):
            check_shape(torch.zeros(2, 3), "N * 3")

    def test_not_a_tensor(self):
        msg = "uv: expected a torch.Tensor of shape (N 2), found ndarray"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_shape(np.zeros((4, 2)), "N 2", "uv")
        with pytest.raises(ShapeError, match="found list"):
            check_shape([[0.0, 0.0]], "N 2", "uv")

    def test_default_name(self):
        with pytest.raises(ShapeError, match=r"^tensor: expected shape"):
            check_shape(torch.zeros(2), "3")

    def test_error_is_a_torchrecon_error_on_one_line(self):
        with pytest.raises(TorchreconError) as info:
            check_shape(torch.zeros(2, 2), "N 3", "x")
        assert "\n" not in str(info.value)

    def test_a_failed_call_may_leave_earlier_bindings(self):
        # names bound before the mismatch stay bound; callers pass a fresh dict per check set
        dims: dict[str, int] = {}
        with pytest.raises(ShapeError):
            check_shape(torch.zeros(2, 5), "B 3", "x", dims=dims)
        assert dims == {"B": 2}

    def test_device_and_dtype_do_not_matter(self, device, dtype):
        x = torch.zeros(2, 3, device=device, dtype=dtype)
        assert check_shape(x, "N 3") == {"N": 2}
        assert check_shape(x.long(), "N 3") == {"N": 2}


class TestCheckFinite:
    def test_finite_passes(self, device, dtype):
        check_finite(torch.ones(3, 2, device=device, dtype=dtype), "x")
        check_finite(torch.ones(3, 2, dtype=torch.long), "ints")

    def test_counts_and_first_position(self):
        x = torch.zeros(3, 4)
        x[1, 2] = float("nan")
        x[2, 0] = float("inf")
        x[2, 3] = -float("inf")
        msg = "depth: expected finite values, found 3 NaN/Inf (first at (1, 2))"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_finite(x, "depth")

    def test_default_name(self):
        with pytest.raises(ShapeError, match=r"^tensor: .*first at \(0,\)"):
            check_finite(torch.tensor([float("nan")]))


class TestCheckSameDeviceDtype:
    def test_same_passes(self, device, dtype):
        a = torch.zeros(2, device=device, dtype=dtype)
        check_same_device_dtype(a, a.clone(), torch.ones(5, device=device, dtype=dtype))
        check_same_device_dtype()
        check_same_device_dtype(a)

    def test_dtype_mismatch_names_both(self):
        a, b = torch.zeros(2), torch.zeros(2, dtype=torch.float64)
        msg = "dirs: expected dtype torch.float32 on device cpu like origins, found dtype torch.float64 on device cpu"
        with pytest.raises(ShapeError, match="^" + re.escape(msg) + "$"):
            check_same_device_dtype(a, b, names=("origins", "dirs"))

    def test_default_names_point_at_the_odd_one(self):
        a = torch.zeros(2)
        with pytest.raises(ShapeError, match=r"^arg2: .* like arg0, found dtype torch.int64"):
            check_same_device_dtype(a, a, a.long())

    @pytest.mark.skipif(
        not torch.cuda.is_available(), reason="CUDA is not available on this machine"
    )
    def test_device_mismatch(self):
        with pytest.raises(ShapeError, match=r"on device cuda"):
            check_same_device_dtype(torch.zeros(2), torch.zeros(2, device="cuda"))
