"""An independent cross-check of the tracer with POV-Ray 3.7.

:func:`write_pov` writes a ``.pov`` file for a :class:`~torchrecon.sim.scenes.Scene` (spheres and
ellipsoids; other shapes are refused) with the same pinhole camera and a monitor whose emitted
colour encodes its continuous coordinates: red = (col + 0.5) / n_cols, green = (row + 0.5) /
n_rows, blue = 1 on the screen (0 off it). Emission only, ``assumed_gamma 1``, no reflection,
no Fresnel, no anti-aliasing, 16-bit PNG output. :func:`render_povray` runs ``povray`` and
:func:`decode_monitor_image` turns the PNG back into monitor (row, col) per camera pixel, to be
compared with the tracer's centre-ray ``monitor_rc``.

Camera mapping. POV-Ray is left-handed with y up, but a camera given by explicit
``location/direction/right/up`` vectors (no ``look_at``) uses them literally: the ray through
image position ``(sx, sy)`` in ``[0, 1]^2`` (left to right, top to bottom) is
``direction + (sx - 0.5) right + (0.5 - sy) up``. So the scene keeps our (right-handed) world
coordinates unchanged: ``right`` is the camera's +x axis scaled by ``W / fx``, ``up`` its -y
axis scaled by ``H / fy``, and ``direction`` its +z axis plus the principal-point offset. POV-Ray
puts the centre of pixel ``x`` at ``sx = (x + 0.5) / W``, the convention of the OpenCV camera
(pixel centres at integers) after the half-pixel shift that ``_povray_camera`` applies; the
bare-monitor calibration (tests/sim/test_povray.py) checks it to ~0.01 monitor pixel.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import torch

from torchrecon.errors import DeviceError, FormatError, ShapeError
from torchrecon.fileio import atomic_write_text
from torchrecon.sim.scenes import Scene
from torchrecon.sim.shapes import Ellipsoid, Sphere


def povray_executable() -> str | None:
    """Path of the ``povray`` executable, or None where it is not installed."""
    return shutil.which("povray")


def _v(x) -> str:
    x = [float(a) for a in torch.as_tensor(x).reshape(-1).tolist()]
    return "<" + ", ".join(f"{a:.17g}" for a in x) + ">"


def _matrix(R: torch.Tensor, t: torch.Tensor) -> str:
    """POV-Ray ``matrix`` for p' = R p + t (POV-Ray uses row vectors: rows = R's columns)."""
    vals = [R[r, c] for c in range(3) for r in range(3)] + list(t)
    return "matrix <" + ", ".join(f"{float(a):.17g}" for a in vals) + ">"


def _povray_camera(K: torch.Tensor, T_world_cam: torch.Tensor, W: int, H: int) -> str:
    K = K.double()
    T = T_world_cam.double()
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    if abs(float(skew)) > 1e-12:
        raise ShapeError(f"povray camera: expected zero skew, found {float(skew)}")
    R, c = T[:3, :3], T[:3, 3]
    ex, ey, ez = R[:, 0], R[:, 1], R[:, 2]
    # the centre of pixel u is at sx = (u + 0.5) / W: camera x = (u - cx) / fx
    # = a + (sx - 0.5) W / fx  =>  a = (W / 2 - 0.5 - cx) / fx   (and likewise for y)
    a = (W / 2.0 - 0.5 - cx) / fx
    b = (H / 2.0 - 0.5 - cy) / fy
    direction = ez + a * ex + b * ey
    right = ex * (W / fx)
    up = -ey * (H / fy)
    return (
        "camera {\n  perspective\n"
        f"  location {_v(c)}\n  direction {_v(direction)}\n"
        f"  right {_v(right)}\n  up {_v(up)}\n}}\n"
    )


def _monitor_object(monitor) -> str:
    w, h = monitor.width_m, monitor.height_m
    T = monitor.T_world_monitor.double()
    thick = 1e-3 * max(w, h)
    # u = x / w + 0.5, v = y / h + 0.5 in the monitor frame; average of three pigments -> x3
    return f"""box {{
  <{-w / 2:.17g}, {-h / 2:.17g}, 0>, <{w / 2:.17g}, {h / 2:.17g}, {thick:.17g}>
  texture {{
    pigment {{
      average
      pigment_map {{
        [1 gradient x color_map {{ [0 rgb <0, 0, 0>] [1 rgb <3, 0, 0>] }}
           scale <{w:.17g}, 1, 1> translate <{-w / 2:.17g}, 0, 0>]
        [1 gradient y color_map {{ [0 rgb <0, 0, 0>] [1 rgb <0, 3, 0>] }}
           scale <1, {h:.17g}, 1> translate <0, {-h / 2:.17g}, 0>]
        [1 rgb <0, 0, 3>]
      }}
    }}
    finish {{ ambient 0 diffuse 0 specular 0 reflection 0 emission 1 }}
  }}
  {_matrix(T[:3, :3], T[:3, 3])}
}}
"""


def _object(obj, T_tt: torch.Tensor | None) -> str:
    s = obj.shape
    ior = obj.ior
    if not bool(torch.all(ior == ior[0])):
        raise ShapeError(
            "povray export: expected one IOR for all channels, found a per-channel IOR"
        )
    if isinstance(s, Sphere):
        geom = f"sphere {{ <0, 0, 0>, {s.radius:.17g}\n  translate {_v(s.center)}\n"
    elif isinstance(s, Ellipsoid):
        geom = f"sphere {{ <0, 0, 0>, 1\n  scale {_v(s.radii)}\n  {_matrix(s.rotation, s.center)}\n"
    else:
        raise ShapeError(
            f"povray export: expected Sphere or Ellipsoid objects, found {type(s).__name__}"
        )
    tt = "" if T_tt is None else f"  {_matrix(T_tt[:3, :3].double(), T_tt[:3, 3].double())}\n"
    return (
        geom
        + "  texture { pigment { rgbf <1, 1, 1, 1> }\n"
        + "    finish { ambient 0 diffuse 0 specular 0 phong 0 reflection 0 } }\n"
        + f"  interior {{ ior {float(ior[0]):.17g} }}\n"
        + tt
        + "}\n"
    )


def write_pov(
    scene: Scene,
    path: str | os.PathLike,
    camera: int = 0,
    monitor_position: int = 0,
    turntable_angle: float = 0.0,
    max_trace_level: int = 64,
) -> None:
    """Write a POV-Ray 3.7 scene of ``scene`` seen by camera ``camera`` (atomically).

    Only spheres and ellipsoids with one IOR for all channels are exported; opaque objects
    are not (the cross-check compares monitor coordinates, which they would hide).
    """
    cams = scene.rig.cameras
    cam = cams[camera]
    monitor = scene.rig.monitor_at(monitor_position)
    T_tt = None
    if turntable_angle != 0.0:
        if scene.rig.turntable is None:
            raise ShapeError("turntable_angle: the scene has no turntable")
        T_tt = scene.rig.turntable.transform(turntable_angle, torch.zeros((), dtype=torch.float64))
    parts = [
        "#version 3.7;\n",
        "// written by torchrecon.sim.povray: monitor colour = (col, row) coordinates\n",
        f"global_settings {{ assumed_gamma 1.0 max_trace_level {max_trace_level} "
        "adc_bailout 0.0000001 ambient_light rgb <0, 0, 0> }\n",
        "background { rgb <0, 0, 0> }\n",
        _povray_camera(cam.K[0], cam.T_world_cam[0], cam.width, cam.height),
        _monitor_object(monitor),
    ]
    parts += [_object(ob, T_tt) for ob in scene.objects]
    atomic_write_text(Path(path), "".join(parts))


def decode_monitor_image(
    image: np.ndarray, n_rows: int, n_cols: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Monitor coordinates from a coordinate-coded render.

    Args:
        image: ``(H, W, 3)`` RGB in [0, 1] (red = (col + 0.5) / n_cols, green = (row + 0.5) /
            n_rows, blue = 1 where the monitor is seen).

    Returns:
        ``rc (H, W, 2)`` float64 (row, col) and ``valid (H, W)`` bool.
    """
    img = torch.as_tensor(np.asarray(image, dtype=np.float64))
    check = img.shape
    if img.dim() != 3 or check[-1] != 3:
        raise ShapeError(f"decode_monitor_image: expected (H, W, 3), found {tuple(check)}")
    row = img[..., 1] * n_rows - 0.5
    col = img[..., 0] * n_cols - 0.5
    return torch.stack([row, col], -1), img[..., 2] > 0.5


def render_povray(
    scene: Scene,
    workdir: str | os.PathLike | None = None,
    camera: int = 0,
    monitor_position: int = 0,
    turntable_angle: float = 0.0,
    timeout: float = 300.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Render ``scene`` with POV-Ray and decode the monitor coordinate of every pixel.

    Returns:
        ``rc (H, W, 2)`` float64 continuous monitor (row, col) and ``valid (H, W)`` bool (the
        pixel sees the monitor).

    Raises:
        DeviceError: povray is not installed, failed or timed out.
    """
    import cv2

    exe = povray_executable()
    if exe is None:
        raise DeviceError("povray: expected the povray executable on PATH, found none")
    cam = scene.rig.cameras[camera]
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        pov = Path(tmp) / "scene.pov"
        png = Path(tmp) / "scene.png"
        write_pov(scene, pov, camera, monitor_position, turntable_angle)
        cmd = [
            exe,
            f"+I{pov.name}",
            f"+O{png.name}",
            f"+W{cam.width}",
            f"+H{cam.height}",
            "-A",
            "+FN16",
            "-D",
            "-P",
            "-V",
            "+WT1",
            "File_Gamma=1.0",
            "Output_Alpha=off",
        ]
        try:
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise DeviceError(f"povray: timed out after {timeout} s") from exc
        if proc.returncode != 0 or not png.is_file():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
            raise DeviceError(f"povray: exit status {proc.returncode}: {tail[0]}")
        raw = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16:
        raise FormatError(
            f"povray: expected a 16-bit PNG, found {None if raw is None else raw.dtype}"
        )
    rgb = raw[..., 2::-1].astype(np.float64) / 65535.0
    return decode_monitor_image(rgb, scene.rig.monitor.n_rows, scene.rig.monitor.n_cols)


__all__ = ["povray_executable", "write_pov", "render_povray", "decode_monitor_image"]
