"""Session fixtures: tiny virtual-lab scenes (see scenes.py)."""

from __future__ import annotations

import pytest

from tests.devices.scenes import write_scene


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> str:
    """Two monitor positions x two turntable angles, noise 0.01: 4 views."""
    return write_scene(tmp_path_factory.mktemp("scenes") / "tiny.yaml")


@pytest.fixture(scope="session")
def one_view_scene(tmp_path_factory) -> str:
    """One view (no turntable, one monitor position)."""
    return write_scene(
        tmp_path_factory.mktemp("scenes") / "one.yaml",
        **{"rig.turntable": None, "rig.monitor_positions": [0.0]},
    )
