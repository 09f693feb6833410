"""Shared fixtures: every test that takes ``device``/``dtype`` runs on each device and dtype.

CUDA is always a parametrisation; on a machine without it those cases are reported as skipped
(with the reason), not silently dropped, so the test IDs show what ran where.
"""

from __future__ import annotations

import pytest
import torch

from tests.op_testing import DEVICE_PARAMS, DTYPE_PARAMS


@pytest.fixture(params=DEVICE_PARAMS)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=DTYPE_PARAMS)
def dtype(request) -> torch.dtype:
    return request.param


def pytest_configure(config):
    torch.set_num_threads(max(1, min(2, torch.get_num_threads())))
