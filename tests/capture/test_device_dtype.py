"""Capture ops across devices, dtypes and batches: monitor-image rendering (full images and the
line fast path) and the per-frame noise generators."""

from __future__ import annotations

import pytest
import torch

from tests.op_testing import OpTester, assert_close, assert_follows
from tests.sim.helpers import camera, fronto_monitor, glass_ball, scene
from torchrecon.capture.simulate import frame_generator, render_monitor_images

N_ROWS, N_COLS = 16, 20


def tiny_scene():
    return scene(
        [glass_ball()],
        cam=camera(width=12, height=10),
        monitor=fronto_monitor(n_rows=N_ROWS, n_cols=N_COLS),
        supersample=2,
    )


_TRACES: dict = {}


def traced(device, dtype):
    """The tiny scene traced once per (device, dtype)."""
    key = (str(device), dtype)
    if key not in _TRACES:
        _TRACES[key] = tiny_scene().trace(dtype=dtype, device=device)
    return _TRACES[key]


def row_images(t: int, seed: int = 0) -> torch.Tensor:
    """``(t, n_rows, n_cols, 3)`` display values constant along each row (float64)."""
    g = torch.Generator().manual_seed(seed)
    v = torch.rand(t, N_ROWS, 1, 3, generator=g, dtype=torch.float64)
    return v.expand(t, N_ROWS, N_COLS, 3).contiguous()


class TestRenderMonitorImages(OpTester):
    """A batch of monitor images renders as each image alone (the trace is shared)."""

    batch_dims = (None, 0)
    batch_size = 3

    def op(self, trace, images):
        return render_monitor_images(trace, images)

    def inputs(self, batch, device, dtype):
        g = torch.Generator().manual_seed(1)
        imgs = torch.rand(batch, N_ROWS, N_COLS, 3, generator=g, dtype=torch.float64)
        return traced(device, dtype), imgs.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 10, 12, 3)]

    @pytest.mark.parametrize("axis", ["row", "col"])
    def test_line_fast_path_equals_the_full_render(self, axis, device, dtype):
        trace = traced(device, dtype)
        g = torch.Generator().manual_seed(2)
        if axis == "row":
            lines = torch.rand(2, N_ROWS, 1, 3, generator=g, dtype=torch.float64)
        else:
            lines = torch.rand(2, 1, N_COLS, 3, generator=g, dtype=torch.float64)
        imgs = lines.expand(2, N_ROWS, N_COLS, 3).contiguous().to(device, dtype)
        fast = render_monitor_images(trace, imgs)
        full = trace.render(imgs)
        assert_follows(fast, device, dtype)
        assert_close(fast, full, rtol=0.0, atol=1e-6 if dtype == torch.float32 else 1e-12)

    def test_white_and_black(self, device, dtype):
        trace = traced(device, dtype)
        imgs = torch.stack([torch.zeros(N_ROWS, N_COLS, 3), torch.ones(N_ROWS, N_COLS, 3)])
        out = render_monitor_images(trace, imgs.to(device, dtype), clip=False)
        black, white = out[0], out[1]
        # black: only the ambient and the background; white: plus the full transport (rho)
        assert_close(white - black, trace.rho().to(device, dtype) * trace.monitor.brightness)

    def test_float32_images_on_a_float64_trace(self, device):
        trace = traced(device, torch.float64)
        imgs = row_images(1).to(device)
        a = render_monitor_images(trace, imgs.float())
        b = render_monitor_images(trace, imgs)
        assert a.dtype == torch.float32 and b.dtype == torch.float64
        assert_close(a.double(), b, rtol=0.0, atol=1e-6)

    def test_uint8_images(self, device):
        trace = traced(device, torch.float32)
        imgs = (row_images(1) * 255).round().to(torch.uint8).to(device)
        out = render_monitor_images(trace, imgs)
        assert_follows(out, device, torch.float32)
        assert_close(out, render_monitor_images(trace, imgs.float() / 255))


class TestFrameNoise:
    def test_generator_is_a_function_of_seed_index_burst(self):
        def draw(*key):
            return torch.randn(8, generator=frame_generator(*key))

        assert torch.equal(draw(3, 5), draw(3, 5))
        assert torch.equal(draw(3, 5, 0), draw(3, 5))
        keys = [(3, 5), (3, 6), (4, 5), (3, 5, 1), (3, 5, 2), (5, 3)]
        draws = [draw(*k) for k in keys]
        for i in range(len(keys)):
            for j in range(i):
                assert not torch.equal(draws[i], draws[j]), (keys[i], keys[j])

    def test_each_key_word_is_taken_modulo_2_32(self):
        b = torch.randn(4, generator=frame_generator(1, 7))
        assert torch.equal(torch.randn(4, generator=frame_generator(1, 2**32 + 7)), b)
        assert torch.equal(torch.randn(4, generator=frame_generator(2**32 + 1, 7)), b)

    def test_render_noise_follows_the_images_and_is_seeded(self, device, dtype):
        trace = traced(device, dtype)
        imgs = row_images(2).to(device, dtype)
        clean = trace.render(imgs, clip=False)
        a = trace.render(imgs, noise_sigma=0.02, generator=frame_generator(0, 1), clip=False)
        b = trace.render(imgs, noise_sigma=0.02, generator=frame_generator(0, 1), clip=False)
        c = trace.render(imgs, noise_sigma=0.02, generator=frame_generator(0, 2), clip=False)
        assert_follows((a, c), device, dtype)
        assert torch.equal(a, b) and not torch.equal(a, c)
        # the noise is the generator's draw in the images' dtype, scaled by sigma
        want = torch.randn(clean.shape, generator=frame_generator(0, 1), dtype=dtype)
        assert_close(a - clean, 0.02 * want.to(device), rtol=0.0, atol=1e-6)
        clipped = trace.render(imgs, noise_sigma=0.02, generator=frame_generator(0, 1))
        assert float(clipped.min()) >= 0.0 and float(clipped.max()) <= 1.0


class TestPlanImages:
    """Monitor images made from a plan follow the device and dtype asked for."""

    def test_device_dtype_and_values(self, device, dtype):
        from torchrecon.capture.monitor_images import PlanImages
        from torchrecon.matting.plan import make_plan

        plan = PlanImages.from_plan(make_plan(N_ROWS, N_COLS, 12, n_gray=1).to_json(), gamma=2.2)
        idx = list(range(len(plan)))
        out = plan.images(idx, dtype=dtype, device=device)
        assert_follows(out, device, dtype)
        ref = plan.images(idx)  # float32 on the CPU
        # the same quantised values; another device's pow may round a tie to the next 8-bit step
        atol = 0.0 if str(device) == "cpu" else 1.0 / 255 + 1e-7
        assert_close(out.cpu().float(), ref, rtol=0.0, atol=atol)
