"""The five turntable scenes at one angle (docs/images/turntable_scenes.png).

Top row: each scene's camera image (256 x 256) with the monitor showing a checkerboard, the
object turned by 30 degrees. Bottom row: what :func:`torchrecon.fullmodel.simulate_turntable`
gives there: grey where the silhouette has no correspondence (total internal reflection, light
past the monitor), blue where the pixel's ray crossed two interfaces, orange where it crossed
four or more (it left and re-entered the object).

    python tools/figure_turntable_scenes.py --out docs/images/turntable_scenes.png
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import torch

from torchrecon.fullmodel import TURNTABLE_SHAPES, simulate_turntable, turntable_scene_path
from torchrecon.sim import load_scene


def checkerboard(n_rows: int, n_cols: int, squares: int = 28) -> torch.Tensor:
    r = torch.arange(n_rows)[:, None] * squares // n_rows
    c = torch.arange(n_cols)[None, :] * squares // n_cols
    return ((r + c) % 2).to(torch.float32)[..., None].expand(n_rows, n_cols, 3).contiguous()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="docs/images/turntable_scenes.png")
    p.add_argument("--angle", type=float, default=30.0, help="turntable angle, degrees")
    a = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    angle = math.radians(a.angle)
    fig, axes = plt.subplots(2, len(TURNTABLE_SHAPES), figsize=(2.4 * len(TURNTABLE_SHAPES), 5))
    for k, name in enumerate(TURNTABLE_SHAPES):
        scene = load_scene(turntable_scene_path(name))
        m = scene.rig.monitor
        img = scene.trace(turntable_angle=angle).render(checkerboard(m.n_rows, m.n_cols))
        v = _one_view(scene, angle)
        axes[0, k].imshow(np.clip(img.numpy() ** (1 / 2.2), 0, 1))
        axes[0, k].set_title(name)
        axes[1, k].imshow(v)
        for ax in axes[:, k]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[1, 0].set_ylabel("correspondences")
    fig.tight_layout()
    fig.savefig(a.out, dpi=80)
    print(f"wrote {a.out}")
    return 0


def _one_view(scene, angle: float) -> np.ndarray:
    """RGB ``(H, W, 3)``: grey = silhouette without a correspondence, blue = valid with two
    interfaces, orange = valid with four or more."""
    scene.rig.turntable.angles = [angle]  # the one view shown
    st = simulate_turntable(scene)
    sil = st.views.silhouettes[0].numpy()
    valid = st.views.correspondences[0].valid.numpy()
    nint = st.n_interfaces[0].numpy()
    out = np.ones(sil.shape + (3,))
    out[sil] = (0.6, 0.6, 0.6)
    out[valid & (nint == 2)] = (0.12, 0.47, 0.71)
    out[valid & (nint >= 4)] = (1.0, 0.5, 0.05)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
