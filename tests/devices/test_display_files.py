"""The files display handshake and the null display."""

from __future__ import annotations

import threading
import time

import pytest
import torch

from torchrecon.devices import open_display
from torchrecon.devices.display_files import FilesDisplay
from torchrecon.errors import DeviceError, ShapeError
from torchrecon.fileio import read_image, read_json


def _player(root, stop, seen):
    """A fake external player: confirms each request after reading its image."""
    last = 0
    while not stop.is_set():
        try:
            req = read_json(root / "request.json")
        except Exception:
            time.sleep(0.005)
            continue
        if req["seq"] != last:
            seen.append(float(read_image(root / req["image"]).mean()))
            tmp = root / "shown.tmp"
            tmp.write_text(str(req["seq"]))
            tmp.replace(root / "shown")
            last = req["seq"]
        time.sleep(0.005)


class TestFilesDisplay:
    def test_handshake(self, tmp_path):
        disp = open_display(f"files:{tmp_path}?rows=4&cols=6&timeout=5&poll=0.005")
        stop, seen = threading.Event(), []
        t = threading.Thread(target=_player, args=(tmp_path, stop, seen), daemon=True)
        t.start()
        try:
            disp.show(torch.zeros(4, 6, 3))
            disp.show(torch.ones(4, 6, 3))
        finally:
            stop.set()
            t.join(2)
        assert seen == [0.0, 1.0] and disp.shape == (4, 6)
        assert sorted(p.name for p in tmp_path.glob("show_*.png")) == [
            "show_00001.png",
            "show_00002.png",
        ]
        # a new session never reuses a number the player already confirmed
        assert FilesDisplay(tmp_path).seq == 2

    def test_timeout_names_the_fix(self, tmp_path):
        disp = FilesDisplay(tmp_path, timeout_s=0.05, poll_s=0.01)
        with pytest.raises(
            DeviceError,
            match=r"no player confirmed image 1 .*timed out after 0.05 s; the player must write 1 into",
        ):
            disp.show(torch.zeros(2, 2, 3))

    def test_bad_input(self, tmp_path):
        disp = FilesDisplay(tmp_path, shape=(4, 4), timeout_s=0.01)
        with pytest.raises(ShapeError):
            disp.show(torch.zeros(5, 4, 3))
        with pytest.raises(DeviceError, match="both rows and cols"):
            open_display(f"files:{tmp_path}?rows=4")
        with pytest.raises(DeviceError, match="bits=8 or 16"):
            FilesDisplay(tmp_path, bits=12)

    def test_null_display(self):
        d = open_display("none:")
        d.show(torch.zeros(3, 3, 3))
        assert d.shape is None and d.move_to_position(1) is False
