"""Tiny virtual-lab scenes for the device and acquisition tests."""

from __future__ import annotations

import yaml

TINY = {
    "name": "tiny",
    "rig": {
        "camera": {"width": 40, "height": 30, "fov_x": 0.40},
        "cameras": [
            {
                "name": "cam0",
                "eye": [0.0, -0.6, 0.1],
                "target": [0.0, 0.0, 0.1],
                "up": [0.0, 0.0, 1.0],
            }
        ],
        "monitor": {
            "n_rows": 32,
            "n_cols": 32,
            "width_m": 0.4,
            "height_m": 0.4,
            "center": [0.0, 0.2, 0.1],
            "normal": [0.0, 1.0, 0.0],
            "up": [0.0, 0.0, 1.0],
            "gamma": 2.2,
            "brightness": 1.0,
        },
        "monitor_positions": [0.0, 0.05],
        "turntable": {"axis_point": [0.0, 0.0, 0.1], "axis_dir": [0.0, 0.0, 1.0], "n_angles": 2},
    },
    "objects": [
        {
            "name": "ball",
            "shape": {"type": "sphere", "center": [0.01, 0.0, 0.1], "radius": 0.05},
            "ior": 1.5,
            "absorption": 0.0,
        }
    ],
    "ambient": [0.02, 0.02, 0.02],
    "noise_sigma": 0.01,
    "supersample": 1,
    "tir": "drop",
    "max_bounces": 8,
}


def write_scene(path, **changes) -> str:
    doc = yaml.safe_load(yaml.safe_dump(TINY))
    for key, value in changes.items():
        cur = doc
        *head, last = key.split(".")
        for h in head:
            cur = cur[h]
        if value is None:
            cur.pop(last, None)
        else:
            cur[last] = value
    path.write_text(yaml.safe_dump(doc))
    return str(path)
