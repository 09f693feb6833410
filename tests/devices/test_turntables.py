"""Serial turntable protocol against a fake port; the manual turntable with a fake person."""

from __future__ import annotations

import math

import pytest

from torchrecon.devices import DeviceContext, open_turntable
from torchrecon.devices.prompt import ask_terminal
from torchrecon.devices.turntable_manual import ManualTurntable
from torchrecon.devices.turntable_serial import SerialTurntable
from torchrecon.errors import DeviceError


class FakePort:
    """A controller following the documented protocol; ``mute`` drops replies, ``limit``
    refuses moves beyond it, replies arrive in pieces like a real serial line."""

    def __init__(self, mute=False, limit=360.0, backlash=0.0):
        self.angle = 10.0
        self.mute = mute
        self.limit = limit
        self.backlash = backlash
        self.out: list[bytes] = []
        self.log: list[str] = []
        self.closed = False

    def write(self, data: bytes) -> None:
        cmd = data.decode().strip()
        self.log.append(cmd)
        if self.mute:
            return
        if cmd == "PING":
            reply = "OK TT-1"
        elif cmd == "HOME":
            self.angle = 0.0
            reply = "OK"
        elif cmd == "POS?":
            reply = f"POS {self.angle:.3f}"
        elif cmd.startswith("MOVE "):
            a = float(cmd.split()[1])
            if a > self.limit:
                reply = "ERR beyond limit"
            else:
                self.angle = a + self.backlash
                reply = f"OK {self.angle:.3f}"
        else:
            reply = "ERR unknown command"
        text = (reply + "\n").encode()
        self.out += [text[:3], text[3:]]

    def readline(self) -> bytes:
        return self.out.pop(0) if self.out else b""

    def close(self):
        self.closed = True


class TestSerialTurntable:
    def test_protocol(self):
        port = FakePort()
        tt = SerialTurntable(port, timeout_s=1.0, home=True)
        assert port.log[:3] == ["PING", "HOME", "POS?"] and tt.angle() == 0.0
        got = tt.rotate_to(math.radians(90))
        assert port.log[-1] == "MOVE 90.0000" and got == pytest.approx(math.radians(90))
        # angles beyond a turn are sent modulo 360 and reported on the requested branch
        got = tt.rotate_to(math.radians(370))
        assert port.log[-1] == "MOVE 10.0000" and got == pytest.approx(math.radians(370))
        assert tt.angle() == pytest.approx(math.radians(10))
        tt.close()
        assert port.closed

    def test_reports_reached_angle(self):
        tt = SerialTurntable(FakePort(backlash=0.4), timeout_s=1.0)
        assert math.degrees(tt.rotate_to(math.radians(45))) == pytest.approx(45.4)

    def test_error_reply(self):
        tt = SerialTurntable(FakePort(limit=180), timeout_s=1.0)
        with pytest.raises(DeviceError, match="'MOVE 200.0000' refused: beyond limit"):
            tt.rotate_to(math.radians(200))

    def test_silent_controller_times_out(self):
        with pytest.raises(DeviceError, match=r"no reply to 'PING' within 0.05 s; check the port"):
            SerialTurntable(FakePort(mute=True), timeout_s=0.05)

    def test_missing_pyserial(self):
        try:
            import serial  # noqa: F401

            pytest.skip("pyserial is installed; the missing-package message cannot be shown")
        except ImportError:
            pass
        with pytest.raises(
            DeviceError, match="needs pyserial, which is not installed; pip install pyserial"
        ):
            open_turntable("serial:/dev/ttyUSB0")


class TestManualTurntable:
    def test_asks_and_accepts_answer(self):
        asked = []
        answers = iter(["", "30.3", "35", "30"])
        tt = ManualTurntable(
            ask=lambda msg, t: asked.append((msg, t)) or next(answers), timeout_s=7
        )
        assert tt.rotate_to(math.radians(30)) == pytest.approx(math.radians(30))
        assert "turn the turntable to 30.0 degrees" in asked[0][0] and asked[0][1] == 7
        assert tt.rotate_to(math.radians(30)) == pytest.approx(math.radians(30.3))
        # too far off: asked again
        assert tt.rotate_to(math.radians(30)) == pytest.approx(math.radians(30))
        assert asked[-1][0].startswith("that is 5.0 degrees off")

    def test_gives_up(self):
        tt = ManualTurntable(ask=lambda m, t: "90")
        with pytest.raises(DeviceError, match="0.0 degrees not reached after 3 tries"):
            tt.rotate_to(0.0)

    def test_bad_answer(self):
        tt = ManualTurntable(ask=lambda m, t: "forty")
        with pytest.raises(
            DeviceError, match="expected Enter or an angle in degrees, found 'forty'"
        ):
            tt.rotate_to(1.0)

    def test_uri_and_default_angles(self):
        ctx = DeviceContext(ask=lambda m, t: "")
        tt = open_turntable("manual:?step=90&timeout=5", ctx)
        assert tt.default_angles() == pytest.approx([0, math.pi / 2, math.pi, 3 * math.pi / 2])
        assert tt.timeout_s == 5

    def test_terminal_prompt_times_out(self, monkeypatch):
        import os
        import sys

        r, w = os.pipe()
        try:
            with os.fdopen(r) as stream:
                monkeypatch.setattr(sys, "stdin", stream)
                with pytest.raises(DeviceError, match="nobody pressed Enter within 0.05 s"):
                    ask_terminal("press Enter", 0.05)
                os.write(w, b"12\n")
                assert ask_terminal("again", 1.0) == "12"
        finally:
            os.close(w)


def _has_pyserial() -> bool:
    try:
        import serial  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _has_pyserial(), reason="pyserial is not installed")
class TestSerialOverPty:
    def test_real_port_path(self):
        """pyserial on a pseudo-terminal, a fake controller thread on the other end."""
        import os
        import threading
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: a plain byte pipe like a USB serial port
        stop = threading.Event()

        def controller():
            fake = FakePort()
            buf = b""
            while not stop.is_set():
                try:
                    chunk = os.read(master, 64)
                except OSError:
                    return
                buf += chunk
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    fake.write(line + b"\n")
                    os.write(master, b"".join(fake.out))
                    fake.out.clear()

        t = threading.Thread(target=controller, daemon=True)
        t.start()
        try:
            tt = open_turntable(f"serial:{os.ttyname(slave)}?timeout=2")
            assert tt.rotate_to(math.radians(60)) == pytest.approx(math.radians(60))
            tt.close()
        finally:
            stop.set()
            os.close(slave)
            os.close(master)
