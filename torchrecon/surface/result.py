"""The output of the surface stage: both depth maps, normals, back points, IOR, history.

View 0 is the front view, view 1 the back view (object turned by pi). ``depth[0]`` is the
front surface as seen by camera 0 (``depth_front``); ``depth[1]`` is the back surface as seen by
camera 1 (``depth_back``). Every per-pixel array is indexed by the pixels of its own camera.

On disk (``save(dir)``): ``surface.npz`` (format ``torchrecon.SurfaceResult`` version 1, fields in
docs/surface.md), ``summary.json`` (IOR, energies, counts, timings, config, history),
``front.ply`` and ``back.ply`` (the points of each depth map with their PCA normals) and
``points.ply`` (both together, the object's point cloud). All written atomically.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from torchrecon.config import check_header
from torchrecon.errors import FormatError
from torchrecon.fileio import atomic_save_npz, atomic_write_json, write_ply
from torchrecon.geometry.cameras import PinholeCamera

if TYPE_CHECKING:
    from torchrecon.surface.correspondences import RayCorrespondences
    from torchrecon.surface.pnc import CoupledTerms, PNCConfig

FORMAT_NAME = "torchrecon.SurfaceResult"
FORMAT_VERSION = 1

_ARRAYS = (
    "depth",
    "valid",
    "points",
    "pca_normals",
    "snell_normals",
    "back_points",
    "back_valid",
    "pca_normals_back",
    "snell_normals_back",
    "K",
    "T_world_cam",
)


@dataclass
class SurfaceResult:
    """Reconstructed surfaces of one object from a front and a back view.

    Attributes (``V = 2`` views, ``H x W`` pixels each, object frame, metres):
        depth: ``(V, H, W)`` camera-z depth of the surface facing each camera (0 where invalid).
        valid: ``(V, H, W)`` bool: the pixel's PNC term at its front point was formed.
        points: ``(V, H, W, 3)`` the front points ``c_v + depth r_v``.
        pca_normals: ``(V, H, W, 3)`` PCA normals of ``points`` (facing the camera).
        snell_normals: ``(V, H, W, 3)`` Snell normals at the front points (facing the inside).
        back_points: ``(V, H, W, 3)`` where each pixel's incident ray meets the other surface.
        back_valid: ``(V, H, W)`` bool.
        pca_normals_back, snell_normals_back: ``(V, H, W, 3)`` the two normals at the back
            points.
        K, T_world_cam: ``(V, 3, 3)``, ``(V, 4, 4)`` the cameras (object frame).
        ior: the estimated refractive index.
        energy: final total energy; history: a list of ``{"level", "iter", "energy", "ior", ...}``.
        counts: pixel counts (input masks and what the optimiser masked), per view.
        config: the :class:`~torchrecon.surface.pnc.PNCConfig` as a dict; elapsed_s: wall time.
    """

    depth: torch.Tensor
    valid: torch.Tensor
    points: torch.Tensor
    pca_normals: torch.Tensor
    snell_normals: torch.Tensor
    back_points: torch.Tensor
    back_valid: torch.Tensor
    pca_normals_back: torch.Tensor
    snell_normals_back: torch.Tensor
    K: torch.Tensor
    T_world_cam: torch.Tensor
    ior: float
    energy: float
    history: list[dict] = field(default_factory=list)
    counts: list[dict] = field(default_factory=list)
    config: dict = field(default_factory=dict)
    elapsed_s: float = 0.0

    # ------------------------------------------------------------------ access
    @property
    def depth_front(self) -> torch.Tensor:
        """``(H, W)`` the front surface, camera 0."""
        return self.depth[0]

    @property
    def depth_back(self) -> torch.Tensor:
        """``(H, W)`` the back surface, camera 1 (the back view)."""
        return self.depth[1]

    @property
    def energy_history(self) -> list[float]:
        return [h["energy"] for h in self.history]

    def camera(self, view: int) -> PinholeCamera:
        H, W = self.depth.shape[1:]
        return PinholeCamera(self.K[view], self.T_world_cam[view], W, H)

    def point_cloud(self, view: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(N, 3)`` points and ``(N, 3)`` PCA normals of one view's depth map (``None``: both)."""
        views = (0, 1) if view is None else (view,)
        P, N = [], []
        for v in views:
            m = self.valid[v]
            P.append(self.points[v][m].detach().cpu().numpy())
            N.append(self.pca_normals[v][m].detach().cpu().numpy())
        return np.concatenate(P), np.concatenate(N)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_terms(
        cls,
        views: list[RayCorrespondences],
        depths: torch.Tensor,
        ior: torch.Tensor | float,
        terms: CoupledTerms,
        history: list[dict],
        cfg: PNCConfig | None,
        elapsed: float,
        energy: float,
    ) -> SurfaceResult:
        """The result of depth maps ``depths (V, H, W)`` and their final packed ``terms``."""
        V, H, W = depths.shape
        flat = terms.view * (H * W) + terms.pix  # (N,) index into the (V * H * W) pixels

        def scatter(x: torch.Tensor) -> torch.Tensor:
            out = torch.zeros(V * H * W, *x.shape[1:], dtype=x.dtype, device=depths.device)
            out[flat] = x
            return out.reshape(V, H, W, *x.shape[1:])

        ok_f, ok_b = scatter(terms.ok_front), scatter(terms.ok_back)
        n_f = torch.bincount(terms.view[terms.ok_front], minlength=V)
        n_b = torch.bincount(terms.view[terms.ok_back], minlength=V)
        counts = []
        for v in range(V):
            c = dict(views[v].counts)
            c["valid_in"] = int(views[v].n_valid)
            c["masked_front"] = int(terms.lengths[v] - n_f[v])
            c["masked_back"] = int(terms.lengths[v] - n_b[v])
            c["solved"] = int(n_f[v])
            counts.append(c)

        def g3(x: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
            return torch.where(ok[..., None], scatter(x), torch.zeros((), dtype=x.dtype))

        pts = terms.points.detach()
        zero3 = torch.zeros_like(pts)
        return cls(
            depth=torch.where(ok_f, depths.detach(), torch.zeros_like(depths)),
            valid=ok_f,
            points=torch.where(ok_f[..., None], pts, zero3),
            pca_normals=torch.where(ok_f[..., None], terms.P.detach(), zero3),
            snell_normals=g3(terms.S_front, ok_f),
            back_points=g3(terms.back, ok_b),
            back_valid=ok_b,
            pca_normals_back=g3(terms.P_back, ok_b),
            snell_normals_back=g3(terms.S_back, ok_b),
            K=torch.stack([v.camera.K[0] for v in views]),
            T_world_cam=torch.stack([v.camera.T_world_cam[0] for v in views]),
            ior=float(ior),
            energy=float(energy),
            history=list(history),
            counts=counts,
            config=asdict(cfg) if cfg is not None else {},
            elapsed_s=float(elapsed),
        )

    # ------------------------------------------------------------------ summary
    def summary(self) -> dict[str, Any]:
        return {
            "ior": self.ior,
            "energy": self.energy,
            "iterations": (self.history[-1]["iter"] + 1) if self.history else 0,
            "elapsed_s": self.elapsed_s,
            "solved_pixels": [int(self.valid[v].sum()) for v in range(self.valid.shape[0])],
            "coverage": self.coverage(),
            "counts": self.counts,
        }

    def coverage(self) -> list[float | None]:
        """Per view, the fraction of the silhouette (``counts["object"]``, the pixels that see the
        object) whose front point was solved; None where the silhouette is not counted."""
        out: list[float | None] = []
        for c in self.counts:
            obj = c.get("object")
            out.append(float(c["solved"]) / obj if obj and "solved" in c else None)
        return out

    # ------------------------------------------------------------------ files
    def save(self, out_dir: str | os.PathLike, ply: bool = True) -> Path:
        """Write ``surface.npz``, ``summary.json`` and (``ply``) the point clouds into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(self, k).detach().cpu().numpy() for k in _ARRAYS}
        for k in ("valid", "back_valid"):
            arrays[k] = arrays[k].astype(np.uint8)
        header = {
            "ior": self.ior,
            "energy": self.energy,
            "history": self.history,
            "counts": self.counts,
            "config": self.config,
            "elapsed_s": self.elapsed_s,
        }
        atomic_save_npz(
            out / "surface.npz",
            format=np.array(FORMAT_NAME),
            version=np.array(FORMAT_VERSION),
            header=np.array(json.dumps(header)),
            **arrays,
        )
        atomic_write_json(
            out / "summary.json", {**self.summary(), "config": self.config, "history": self.history}
        )
        if ply:
            for name, view in (("front", 0), ("back", 1), ("points", None)):
                p, n = self.point_cloud(view)
                write_ply(out / f"{name}.ply", p, normals=n)
        return out

    @classmethod
    def load(cls, path: str | os.PathLike, dtype: torch.dtype = torch.float64) -> SurfaceResult:
        """Read ``surface.npz`` (a file or the folder written by :meth:`save`)."""
        p = Path(path)
        if p.is_dir():
            p = p / "surface.npz"
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such surface result")
        z = np.load(p, allow_pickle=False)
        header = {
            "format": str(z["format"]) if "format" in z.files else None,
            "version": int(z["version"]) if "version" in z.files else None,
        }
        check_header(header, FORMAT_NAME, FORMAT_VERSION, str(p), "surface result")
        for k in _ARRAYS:
            if k not in z.files:
                raise FormatError(f"{p}: missing field {k!r}")
        h = json.loads(str(z["header"]))
        kw = {}
        for k in _ARRAYS:
            a = torch.as_tensor(z[k])
            kw[k] = a.to(torch.bool) if k in ("valid", "back_valid") else a.to(dtype)
        return cls(
            **kw,
            ior=float(h["ior"]),
            energy=float(h["energy"]),
            history=h.get("history", []),
            counts=h.get("counts", []),
            config=h.get("config", {}),
            elapsed_s=float(h.get("elapsed_s", 0.0)),
        )


__all__ = ["SurfaceResult", "FORMAT_NAME", "FORMAT_VERSION"]
