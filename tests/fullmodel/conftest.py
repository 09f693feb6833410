"""Shared pieces of the full-model tests: the surface stage's tiniest pair schedule and a small
simulated turntable capture."""

from __future__ import annotations

import pytest

from torchrecon.surface import PNCConfig


def tiny_pair_schedule() -> PNCConfig:
    """A two-level surface schedule of two Adam steps each, no search, no refinement, no
    denoising: the pairs' bookkeeping tested in seconds (not their accuracy)."""
    return PNCConfig(
        strides=(2, 1), iters=(2, 2), search_rounds=0, refine_levels=(), denoise_window=0,
        init_scales=(),
    )  # fmt: skip


@pytest.fixture(scope="module")
def convex12():
    """The correspondences of the convex turntable scene, 12 views of 32 x 32."""
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("convex")), n_views=12, size=32)
    return sim.views.correspondences
