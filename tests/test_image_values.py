"""Stored image values to linear floats: the numpy and torch forms agree, closed-form values."""

import numpy as np
import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.image_values import STORED_MAX, to_unit_float, to_unit_float_tensor


@pytest.mark.parametrize(("np_dtype", "top"), [(np.uint8, 255), (np.uint16, 65535)])
def test_stored_values_divide_by_their_maximum(np_dtype, top):
    stored = np.array([[0, 1, top // 2, top]], dtype=np_dtype)
    want = np.array([[0.0, 1.0 / top, (top // 2) / top, 1.0]], dtype=np.float32)
    got_np = to_unit_float(stored)
    got_t = to_unit_float_tensor(torch.from_numpy(stored))
    assert got_np.dtype == np.float32 and got_t.dtype == torch.float32
    np.testing.assert_allclose(got_np, want, rtol=0, atol=1e-7)
    # the torch form gives the numpy form's float32 numbers, bit for bit
    assert np.array_equal(got_t.numpy(), got_np)
    assert STORED_MAX[torch.from_numpy(stored).dtype] == float(top)


@pytest.mark.parametrize("dtype", [torch.float16, torch.float32, torch.float64])
def test_float_tensors_pass_unchanged(dtype):
    x = torch.tensor([[-0.5, 0.25, 2.0]], dtype=dtype)
    out = to_unit_float_tensor(x)
    assert out is x  # no copy, dtype and device kept


def test_float_arrays_become_float32():
    x = np.array([0.125, 3.0], dtype=np.float64)
    out = to_unit_float(x)
    assert out.dtype == np.float32 and np.array_equal(out, x.astype(np.float32))


def test_other_integer_dtype_is_one_line_naming_the_input():
    with pytest.raises(
        ShapeError, match=r"^monitor values: expected float, uint8 or uint16, found torch.int32$"
    ):
        to_unit_float_tensor(torch.zeros(2, dtype=torch.int32), "monitor values")
