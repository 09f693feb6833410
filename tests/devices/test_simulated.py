"""The virtual lab as devices."""

from __future__ import annotations

import pytest
import torch

from torchrecon.capture.format import FrameRecord
from torchrecon.capture.simulate import frame_generator
from torchrecon.devices import DeviceContext, open_camera, open_display, open_turntable
from torchrecon.errors import DeviceError, ShapeError
from torchrecon.sim.scenes import load_scene


@pytest.fixture
def devices(tiny_scene):
    ctx = DeviceContext()
    return (
        open_camera(f"sim:{tiny_scene}?seed=5", ctx),
        open_display(f"sim:{tiny_scene}", ctx),
        open_turntable(f"sim:{tiny_scene}", ctx),
        load_scene(tiny_scene),
    )


class TestSimCamera:
    def test_matches_render_plus_seeded_noise(self, devices):
        cam, disp, tt, scene = devices
        img = torch.rand(32, 32, 3, generator=torch.Generator().manual_seed(0))
        disp.move_to_position(1)
        tt.rotate_to(scene.rig.turntable.angles[1])
        disp.show(img)
        got = cam.capture(FrameRecord(index=7, file="f.png"))
        trace = scene.trace(
            camera=0, monitor_position=1, turntable_angle=scene.rig.turntable.angles[1]
        )
        clean = trace.render(img[None], clip=False)[0]  # noise first, saturation once
        noise = torch.randn(clean.shape, generator=frame_generator(5, 7), dtype=clean.dtype)
        assert torch.equal(got, (clean + scene.noise_sigma * noise).clamp(0, 1))

    def test_burst_first_is_capture(self, devices):
        cam, disp, _, _ = devices
        disp.show(torch.full((32, 32, 3), 0.5))
        rec = FrameRecord(index=3, file="f.png")
        burst = cam.capture_burst(3, rec)
        assert burst.shape == (3, 30, 40, 3)
        assert torch.equal(burst[0], cam.capture(rec)) and not torch.equal(burst[1], burst[0])

    def test_nothing_shown(self, tiny_scene):
        cam = open_camera(f"sim:{tiny_scene}", DeviceContext())
        with pytest.raises(DeviceError, match="nothing is shown"):
            cam.capture()

    def test_calibration_and_extra(self, devices):
        cam, disp, tt, scene = devices
        c = cam.calibration()
        assert (c.width, c.height) == (40, 30) and torch.allclose(
            c.K, scene.rig.cameras.K[0].double()
        )
        assert cam.manifest_extra() == {
            "scene": "tiny",
            "seed": 5,
            "noise_sigma": scene.noise_sigma,
        }
        assert len(disp.monitor_calib().positions) == 2
        assert tt.default_angles() == pytest.approx(scene.rig.turntable.angles)
        assert tt.axis().dir.tolist() == [0.0, 0.0, 1.0]

    def test_bad_inputs(self, tiny_scene, devices):
        _, disp, _, _ = devices
        with pytest.raises(ShapeError):
            disp.show(torch.zeros(8, 8, 3))
        with pytest.raises(DeviceError, match="position in 0..1"):
            disp.move_to_position(5)
        with pytest.raises(DeviceError, match="camera index in 0..0"):
            open_camera(f"sim:{tiny_scene}?camera=3")
        with pytest.raises(DeviceError, match="expected a scene YAML file"):
            open_camera("sim:no/such.yaml")


class TestSimToF:
    @pytest.mark.slow
    def test_frame_is_the_simulators_and_poses_are_the_robots(self):
        from torchrecon.devices import open_tof
        from torchrecon.sim.tof import load_tof_scene, robot_views

        path = "configs/tof/example_scene.yaml"
        tof = open_tof(f"sim:{path}?view=1&seed=3&supersample=1")
        frame = tof.capture()
        scene, views = load_tof_scene(path)
        T1, T2 = robot_views(**views, dtype=torch.float64)
        ref, _ = scene.render(
            T1.float(), generator=torch.Generator().manual_seed(3000), supersample=1
        )
        assert torch.equal(frame.amplitude, ref.amplitude)
        assert torch.equal(
            torch.nan_to_num(frame.depth, nan=-1.0), torch.nan_to_num(ref.depth, nan=-1.0)
        )
        assert frame.meta["view"] == 1 and torch.allclose(tof.intrinsics().float(), ref.K)
        tof2 = open_tof(f"sim:{path}?view=2")
        assert torch.allclose(tof2.pose(), T2) and torch.allclose(tof.pose(), T1)

    def test_bad_view(self):
        from torchrecon.devices import open_tof

        with pytest.raises(DeviceError, match="view=1 or view=2"):
            open_tof("sim:configs/tof/example_scene.yaml?view=3")
        with pytest.raises(DeviceError, match="expected a ToF scene YAML file"):
            open_tof("sim:nope.yaml")
