"""Small scenes built in code for the virtual-lab tests."""

from __future__ import annotations

import torch

from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.sim import Monitor, Rig, Scene, TransparentObject

ORIGIN_MONITOR_Y = 0.2


def fronto_monitor(n_rows=64, n_cols=80, width_m=0.4, height_m=0.32, y=ORIGIN_MONITOR_Y, z=0.1):
    """A monitor in the plane y = ``y`` facing the camera (normal +y), top edge toward +z."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 0] = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)  # +x: columns
    T[:3, 1] = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)  # +y: rows, down
    T[:3, 2] = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)  # away from the viewer
    T[:3, 3] = torch.tensor([0.0, y, z], dtype=torch.float64)
    return Monitor(n_rows, n_cols, width_m, height_m, T, gamma=2.2, brightness=1.0)


def camera(width=48, height=40, fov_x=0.4, eye=(0.0, -0.6, 0.1), target=(0.0, 0.0, 0.1)):
    return PinholeCamera.looking_at(
        torch.tensor([eye], dtype=torch.float64),
        torch.tensor([target], dtype=torch.float64),
        width,
        height,
        fov_x,
    )


def scene(objects=(), supersample=1, monitor=None, cam=None, **kw) -> Scene:
    rig = Rig(
        cam if cam is not None else camera(), monitor if monitor is not None else fronto_monitor()
    )
    return Scene("test", rig, list(objects), supersample=supersample, **kw)


def glass_ball(radius=0.05, ior=1.5, absorption=0.0, center=(0.0, 0.0, 0.1)):
    from torchrecon.sim import Sphere

    return TransparentObject(Sphere(torch.tensor(center), radius), ior, absorption)
