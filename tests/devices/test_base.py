"""URIs, the backend registry, timeouts."""

from __future__ import annotations

import pytest
import torch

from torchrecon.devices import base
from torchrecon.devices.base import (
    CameraBase,
    DeviceContext,
    as_float_image,
    backends,
    open_camera,
    open_device,
    parse_uri,
    register_backend,
    wait_until,
)
from torchrecon.errors import DeviceError


class TestParseUri:
    def test_scheme_target_options(self):
        u = parse_uri("sim:configs/scenes/sphere.yaml?camera=1&seed=7")
        assert (u.scheme, u.target) == ("sim", "configs/scenes/sphere.yaml")
        assert u.get("camera", 0, int) == 1 and u.get("seed", 0, int) == 7
        assert u.get("noise", 0.5, float) == 0.5

    def test_url_target_kept(self):
        u = parse_uri("opencv:rtsp://host:554/stream")
        assert u.target == "rtsp://host:554/stream" and u.options == {}

    def test_empty_target_and_case(self):
        u = parse_uri("OAK:")
        assert u.scheme == "oak" and u.target == ""

    def test_bool_option(self):
        u = parse_uri("replay:d?check=yes")
        assert u.get("check", False, bool) is True

    @pytest.mark.parametrize("text", ["opencv", "", ":0"])
    def test_bad(self, text):
        with pytest.raises(DeviceError, match="expected"):
            parse_uri(text)

    def test_bad_option_value(self):
        with pytest.raises(
            DeviceError,
            match=r"device 'sim:a.yaml\?seed=x': option 'seed': expected an integer, found 'x'",
        ):
            parse_uri("sim:a.yaml?seed=x").get("seed", 0, int)
        with pytest.raises(DeviceError, match="option 'timeout'"):
            parse_uri("tk:1?timeout=soon").get("timeout", 1.0, float)
        assert parse_uri("tk:1?timeout=2").get("timeout", 1.0, float) == 2.0

    def test_unknown_option(self):
        with pytest.raises(DeviceError, match=r"unknown option 'bogus' \(expected one of: seed\)"):
            parse_uri("sim:a.yaml?bogus=1").check_options(("seed",))


class _Const(CameraBase):
    def __init__(self, value: float):
        self.name = "const"
        self.value = value

    def capture(self, frame=None, timeout_s=None):
        return torch.full((2, 3, 3), self.value)


class TestRegistry:
    def test_user_backend(self, monkeypatch):
        monkeypatch.setattr(base, "_USER", {k: {} for k in base.KINDS})
        register_backend("camera", "const", lambda uri, ctx: _Const(uri.get("v", 0.0, float)))
        cam = open_camera("const:?v=0.25")
        assert float(cam.capture().mean()) == 0.25
        assert "const" in backends("camera")
        assert cam.capture_burst(3).shape == (3, 2, 3, 3)

    def test_string_factory(self, monkeypatch):
        monkeypatch.setattr(base, "_USER", {k: {} for k in base.KINDS})
        register_backend("display", "nul", "torchrecon.devices.display_files:open_null_display")
        d = open_device("display", "nul:")
        d.show(torch.zeros(4, 4, 3))

    def test_entry_point_backend(self, monkeypatch):
        from importlib import metadata

        class EP:
            name, value = "display.wall", "torchrecon.devices.display_files:open_null_display"

        monkeypatch.setattr(base, "_USER", {k: {} for k in base.KINDS})
        monkeypatch.setattr(base, "_ENTRY_POINTS_LOADED", False)
        monkeypatch.setattr(
            metadata, "entry_points", lambda group: [EP()] if group == "torchrecon.devices" else []
        )
        assert "wall" in backends("display")
        open_device("display", "wall:").show(torch.zeros(2, 2, 3))

    def test_unknown_backend(self):
        with pytest.raises(DeviceError, match=r"unknown backend 'nope'; known: .*opencv"):
            open_camera("nope:0")

    def test_bad_kind(self):
        with pytest.raises(DeviceError, match="kind"):
            register_backend("lamp", "x", lambda u, c: None)

    def test_unsupported_knobs(self):
        cam = _Const(0.0)
        with pytest.raises(DeviceError, match="cannot set the exposure"):
            cam.set_exposure(0.01)
        with pytest.raises(DeviceError, match="at least 1"):
            cam.capture_burst(0)

    def test_context_shares(self):
        ctx = DeviceContext()
        made = []
        a = ctx.get_or_create("k", lambda: made.append(1) or object())
        assert ctx.get_or_create("k", lambda: made.append(2)) is a and made == [1]


class TestWaitUntil:
    def test_times_out_with_fix(self):
        t = [0.0]

        def sleep(dt):
            t[0] += dt

        with pytest.raises(DeviceError, match="thing: timed out after 1 s; plug it in"):
            wait_until(
                lambda: False,
                1.0,
                "thing",
                "plug it in",
                poll_s=0.1,
                sleep=sleep,
                clock=lambda: t[0],
            )
        assert 1.0 <= t[0] < 1.2

    def test_returns_when_true(self):
        calls = []
        wait_until(lambda: calls.append(1) or len(calls) >= 3, 5.0, "x", poll_s=0.0)
        assert len(calls) == 3


class TestAsFloatImage:
    def test_dtypes(self):
        import numpy as np

        assert float(as_float_image(np.full((2, 2), 255, np.uint8), "c").max()) == 1.0
        assert as_float_image(np.full((2, 2, 1), 65535, np.uint16), "c").shape == (2, 2, 3)
        with pytest.raises(DeviceError, match="shape"):
            as_float_image(np.zeros((2, 2, 5)), "c")
