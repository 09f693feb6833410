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


def _serve(root, stop, show):
    """A fake external player's handshake: until ``stop``, each new request of ``root`` is handed
    to ``show(request)`` and then confirmed (``shown`` written atomically)."""
    last = 0
    while not stop.is_set():
        try:
            req = read_json(root / "request.json")
        except Exception:
            time.sleep(0.005)
            continue
        if req["seq"] != last:
            show(req)
            tmp = root / "shown.tmp"
            tmp.write_text(str(req["seq"]))
            tmp.replace(root / "shown")
            last = req["seq"]
        time.sleep(0.005)


def _player(root, stop, seen):
    """A fake external player: confirms each request after reading its image."""
    _serve(root, stop, lambda req: seen.append(float(read_image(root / req["image"]).mean())))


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


class TestPlanFrames:
    """A display takes the plan: ``show_frame`` makes the frame's image from the plan; the
    ``files`` display also tells the player the pattern and code, and with ``images=0`` writes no
    PNG (the player draws the frame from them)."""

    @pytest.fixture()
    def plan(self):
        from torchrecon.capture.monitor_images import PlanImages
        from torchrecon.matting.plan import make_plan

        return PlanImages.from_plan(make_plan(6, 8, 10).to_json(), gamma=2.2)

    def _drawing_player(self, root, stop, drawn):
        """A player that draws each frame from the request's pattern and code."""
        from torchrecon.capture.monitor_images import PlanImages

        def draw(req):
            code = req["code"]
            own = PlanImages(code["n_rows"], code["n_cols"], code["xi"],
                             (code["row"]["regions"], code["row"]["period"]),
                             (code["col"]["regions"], code["col"]["period"]),
                             (req["pattern"],), code["gamma"], code["bits"])  # fmt: skip
            drawn.append((req["image"], own.images(0)))

        _serve(root, stop, draw)

    @pytest.mark.parametrize("images", [1, 0])
    def test_files_display_hands_the_plan_on(self, tmp_path, plan, images):
        disp = open_display(f"files:{tmp_path}?timeout=5&poll=0.005&images={images}")
        stop, drawn = threading.Event(), []
        t = threading.Thread(target=self._drawing_player, args=(tmp_path, stop, drawn), daemon=True)
        t.start()
        try:
            shown = [disp.show_frame(plan, i) for i in (0, 1, 5, 9)]
        finally:
            stop.set()
            t.join(2)
        for (name, own), img, i in zip(drawn, shown, (0, 1, 5, 9)):
            assert torch.equal(own, img) and torch.equal(img, plan.images(i))
            if images:
                assert torch.equal(read_image(tmp_path / name), img)  # 8-bit: exact
            else:
                assert name is None
        assert bool(list(tmp_path.glob("show_*.png"))) == bool(images)

    def test_default_show_frame_and_size_check(self, tmp_path, plan):
        from torchrecon.devices import DisplayBase

        shown = []

        class Recorder(DisplayBase):
            def show(self, image, timeout_s=None):
                shown.append(image)

        img = Recorder().show_frame(plan, 3)
        assert torch.equal(img, plan.images(3)) and torch.equal(shown[0], img)
        with pytest.raises(DeviceError, match="it has 4x4 pixels, the plan's images 8x6"):
            FilesDisplay(tmp_path, shape=(4, 4)).show_frame(plan, 0)
