"""The six inconsistency checks between two ToF views of a candidate (section V of the paper).

Notation (all tensors batched over the ``M`` correspondences ``C`` of one candidate):

- ``q1 (M, 3)``: measured points of the view-1 pixels, view-1 camera frame;
- ``q2 (M, 3)``: measured points of the matched view-2 pixels, view-2 camera frame;
- ``uv2 (M, 2)``: the matched view-2 pixels;
- ``T_view1_view2 (4, 4)``: the robot motion ``P`` (``p_view1 = P p_view2``); ``K2 (3, 3)``.

For an opaque surface (a cup, a thermos, a dark patch) the measured points are right, so the two
views agree. For a transparent object the measured points are the table *behind* it (a shadow),
which moves and twists with the camera. Each check returns a score and ``passed`` = "the score
says transparent" (score above its threshold); a candidate is classified transparent only when it
passes all six, in this order (the paper's Fig. 12 stages):

1. ``offset`` (Eq. 2): mean pixel distance between the reprojection ``p_hat = K2 P^-1 q1`` and the
   matched pixels ``uv2`` (the paper sums; the mean does not grow with the region size).
2. ``rotation`` (Eq. 3): the angle (degrees) of the 2D similarity ``uv2 ~ s R p_hat + t``
   (Umeyama's closed form).
3. ``scale`` (Eqs. 4-5): triangulating the two pixel rays, ``m1 q1 ~ P (m2 q2)``, in closed form
   (closest points of two lines); the score is the median of ``max(|1 - m1|, |1 - m2|)``.
4. ``between`` (Eq. 6): the fraction of correspondences whose triangulated point lies at least
   ``between_margin`` metres in front of the measured point, ``|q1| - |q_tri| > margin``.
5. ``plane_angle`` (Eqs. 7-9): the angle (degrees, in [0, 90]) between the least-squares planes of
   the measured points ``q1`` and of the triangulated points.
6. ``twist`` (Eq. 10): the rotation angle (degrees) of one ICP step -- the least-squares rigid
   transform (Kabsch) between ``q1`` and ``P q2`` over the correspondences. A shadow turns about
   the object's foot by about the change of viewing direction, a few tens of degrees for a robot
   step; a twist above ``twist_max`` (60 degrees) cannot come from a shadow and marks a mismatch,
   so that check also requires ``score < twist_max`` (our addition to the paper). With
   ``twist_max_about_normal`` the bound is tested on the rotation about the table's normal
   (:func:`twist_about_normal_score`): a shadow lies on the table, so its correspondences have
   no extent along the normal, and the 3D Kabsch rotation can turn them half a turn about an
   axis in the table plane at no cost (a correspondence mirrored in the plane comes out so).

Every score is a closed-form, differentiable torch expression (device/dtype from the inputs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import ShapeError
from torchrecon.geometry.transforms import se3_inverse, transform_points
from torchrecon.shape_check import check_shape

CHECK_NAMES = ("offset", "rotation", "scale", "between", "plane_angle", "twist")


@dataclass
class CheckThresholds(Settings):
    """Thresholds of the six checks (``configs/tof/thresholds.yaml`` section ``checks``).

    The six thresholds are not bounded: the threshold fit (tools/bench_tof.py) also sets infinite ones.
    """

    field_word: ClassVar[str] = "threshold"

    offset: float = setting(3.0, "check 1: mean reprojection offset (px)")
    rotation: float = setting(3.0, "check 2: in-plane rotation (degrees)")
    scale: float = setting(0.05, "check 3: relative scale change")
    between: float = setting(0.5, "check 4: fraction of points between the views")
    plane_angle: float = setting(20.0, "check 5: angle between the region planes (degrees)")
    twist: float = setting(3.0, "check 6: twist (degrees)")
    between_margin: float = setting(0.01, "check 4: margin (m)", min=0)
    twist_max: float = setting(
        60.0, "degrees: a larger twist than a robot step can cause means a mismatch"
    )
    twist_max_about_normal: bool = setting(
        False,
        "test twist_max on the rotation about the table's normal (a shadow lies on the table: "
        "the 3D twist of its flat correspondences can be a half-turn about an in-plane axis)",
    )


def physical_thresholds() -> CheckThresholds:
    """Thresholds set from the measurement noise of an opaque surface, not fitted to scenes.

    An opaque surface is measured where it is, so in both views it gives scores at the noise
    level of what each score rests on; a threshold a few times that level rejects opaque surfaces
    whatever the scene (docs/tof.md, "Thresholds from the physics"):

    - ``offset`` 2 px: the correspondences pair pixels within ``max_corr_dist`` = 2 px;
    - ``rotation`` 1 deg and ``twist`` 2 deg: the rotation of a rigid surface's correspondences
      is 0 up to the pixel and range noise over a region 20-40 px (3-6 cm) across;
    - ``scale`` 0.03: the two-ray depth factors ``m`` are 1 up to the relative range noise
      (4-10 mm at 0.7-1.2 m: about 1 %), three times that;
    - ``between`` 0.5: a majority of the correspondences must triangulate 1 cm in front of
      their measurement (range noise puts about 16 % there for an opaque surface at 1 cm sigma);
    - ``plane_angle`` 10 deg: the planes fitted to a rigid surface's measured and triangulated
      points agree up to a few degrees of noise.
    """
    return CheckThresholds(
        offset=2.0, rotation=1.0, scale=0.03, between=0.5, plane_angle=10.0, twist=2.0
    )


@dataclass
class CheckResult:
    """One check: its score, the threshold and whether the score says transparent."""

    name: str
    score: float
    threshold: float
    passed: bool
    bound_score: float = math.nan  # twist: the value tested against twist_max

    def as_dict(self) -> dict[str, Any]:
        s = self.score if math.isfinite(self.score) else None
        out = {"score": s, "threshold": self.threshold, "passed": bool(self.passed)}
        if math.isfinite(self.bound_score):
            out["bound_score"] = self.bound_score
        return out


def _check_pair(q1: torch.Tensor, q2: torch.Tensor, T: torch.Tensor) -> None:
    dims = check_shape(q1, "M 3", "q1")
    check_shape(q2, "M 3", "q2", dims=dims)
    check_shape(T, "4 4", "T_view1_view2")
    if dims["M"] < 3:
        raise ShapeError(f"checks: expected at least 3 correspondences, found {dims['M']}")


def reproject(q1: torch.Tensor, T_view1_view2: torch.Tensor, K2: torch.Tensor) -> torch.Tensor:
    """``p_hat (M, 2)``: view-1 points ``q1 (M, 3)`` moved into view 2 and projected with ``K2``."""
    check_shape(q1, "M 3", "q1")
    T21 = se3_inverse(T_view1_view2.to(q1))
    x = transform_points(T21, q1) @ K2.to(q1).T
    return x[:, :2] / x[:, 2:].clamp_min(1e-9)


def offset_score(
    q1: torch.Tensor, uv2: torch.Tensor, T_view1_view2: torch.Tensor, K2: torch.Tensor
) -> torch.Tensor:
    """Check 1 (Eq. 2): mean ``||p_hat - uv2||`` in pixels, a 0-dim tensor."""
    dims = check_shape(q1, "M 3", "q1")
    check_shape(uv2, "M 2", "uv2", dims=dims)
    return (reproject(q1, T_view1_view2, K2) - uv2.to(q1)).norm(dim=-1).mean()


def similarity_2d(
    src: torch.Tensor, dst: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Umeyama: ``dst ~ s R src + t`` for ``src, dst (M, 2)``; returns ``s ()``, ``R (2, 2)``, ``t (2,)``."""
    dims = check_shape(src, "M 2", "src")
    check_shape(dst, "M 2", "dst", dims=dims)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    cov = b.T @ a / a.shape[0]
    U, S, Vh = torch.linalg.svd(cov)
    D = torch.ones(2, dtype=src.dtype, device=src.device)
    D[1] = torch.sign(torch.linalg.det(U @ Vh))
    R = U @ torch.diag(D) @ Vh
    var = (a * a).sum(-1).mean().clamp_min(1e-12)
    s = (S * D).sum() / var
    t = md - s * (R @ ms)
    return s, R, t


def rotation_score(
    q1: torch.Tensor, uv2: torch.Tensor, T_view1_view2: torch.Tensor, K2: torch.Tensor
) -> torch.Tensor:
    """Check 2 (Eq. 3): ``|angle|`` (degrees) of the similarity mapping ``p_hat`` onto ``uv2``."""
    dims = check_shape(q1, "M 3", "q1")
    check_shape(uv2, "M 2", "uv2", dims=dims)
    _, R, _ = similarity_2d(reproject(q1, T_view1_view2, K2), uv2.to(q1))
    return torch.rad2deg(torch.atan2(R[1, 0], R[0, 0]).abs())


def triangulate_scales(
    q1: torch.Tensor, q2: torch.Tensor, T_view1_view2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eqs. 4-5: closest points of the rays ``m1 q1`` (view-1 centre at 0) and ``c2 + m2 R q2``.

    Returns ``m1 (M,)``, ``m2 (M,)`` and the triangulated points ``q_tri (M, 3)`` (view-1 frame,
    the midpoints). Rays that are parallel get ``m1 = m2 = 1``.
    """
    _check_pair(q1, q2, T_view1_view2)
    T = T_view1_view2.to(q1)
    R, c2 = T[:3, :3], T[:3, 3]
    a = q1
    b = q2 @ R.T
    w = -c2.expand_as(a)  # origin1 - origin2
    aa, bb, ab = (a * a).sum(-1), (b * b).sum(-1), (a * b).sum(-1)
    aw, bw = (a * w).sum(-1), (b * w).sum(-1)
    den = aa * bb - ab * ab
    ok = den > 1e-12 * aa * bb
    den_s = torch.where(ok, den, torch.ones_like(den))
    m1 = torch.where(ok, (ab * bw - bb * aw) / den_s, torch.ones_like(den))
    m2 = torch.where(ok, (aa * bw - ab * aw) / den_s, torch.ones_like(den))
    q_tri = 0.5 * (m1.unsqueeze(-1) * a + c2 + m2.unsqueeze(-1) * b)
    return m1, m2, q_tri


def scale_score(q1: torch.Tensor, q2: torch.Tensor, T_view1_view2: torch.Tensor) -> torch.Tensor:
    """Check 3: median of ``max(|1 - m1|, |1 - m2|)``."""
    m1, m2, _ = triangulate_scales(q1, q2, T_view1_view2)
    return torch.maximum((1 - m1).abs(), (1 - m2).abs()).median()


def between_score(
    q1: torch.Tensor, q2: torch.Tensor, T_view1_view2: torch.Tensor, margin: float = 0.01
) -> torch.Tensor:
    """Check 4 (Eq. 6): fraction of correspondences with ``|q1| - |q_tri| > margin``."""
    _, _, q_tri = triangulate_scales(q1, q2, T_view1_view2)
    return ((q1.norm(dim=-1) - q_tri.norm(dim=-1)) > margin).to(q1.dtype).mean()


def plane_normal(points: torch.Tensor) -> torch.Tensor:
    """Unit normal ``(3,)`` of the least-squares plane of ``points (N, 3)`` (smallest singular vector)."""
    check_shape(points, "N 3", "points")
    c = points - points.mean(0)
    _, _, Vh = torch.linalg.svd(c, full_matrices=False)
    return Vh[-1]


def plane_angle_score(
    q1: torch.Tensor, q2: torch.Tensor, T_view1_view2: torch.Tensor
) -> torch.Tensor:
    """Check 5 (Eq. 7): angle (degrees, 0-90) between the planes of ``q1`` and ``q_tri``."""
    _, _, q_tri = triangulate_scales(q1, q2, T_view1_view2)
    n, n2 = plane_normal(q1), plane_normal(q_tri)
    c = (n * n2).sum().abs().clamp(max=1.0)
    return torch.rad2deg(torch.acos(c))


def kabsch(src: torch.Tensor, dst: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares rigid transform ``dst ~ R src + t`` for ``src, dst (M, 3)``: ``R (3, 3)``, ``t (3,)``."""
    dims = check_shape(src, "M 3", "src")
    check_shape(dst, "M 3", "dst", dims=dims)
    ms, md = src.mean(0), dst.mean(0)
    cov = (dst - md).T @ (src - ms)
    U, _, Vh = torch.linalg.svd(cov)
    D = torch.ones(3, dtype=src.dtype, device=src.device)
    D[2] = torch.sign(torch.linalg.det(U @ Vh))
    R = U @ torch.diag(D) @ Vh
    return R, md - R @ ms


def twist_score(q1: torch.Tensor, q2: torch.Tensor, T_view1_view2: torch.Tensor) -> torch.Tensor:
    """Check 6 (Eq. 10): rotation angle (degrees) of the rigid step aligning ``P q2`` onto ``q1``."""
    _check_pair(q1, q2, T_view1_view2)
    q2_in_1 = transform_points(T_view1_view2.to(q1), q2)
    R, _ = kabsch(q2_in_1, q1)
    c = ((torch.diagonal(R).sum() - 1) / 2).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(c))


def twist_about_normal_score(
    q1: torch.Tensor, q2: torch.Tensor, T_view1_view2: torch.Tensor, normal: torch.Tensor
) -> torch.Tensor:
    """The twist about the table's normal (degrees, 0-180), a 0-dim tensor.

    ``q1 (M, 3)`` and ``P q2`` are projected onto the plane normal to ``normal (3,)`` (view-1
    frame) and the least-squares rotation of the 2D rigid step between them is returned. A
    shadow lies on the table, so this is the turn it makes about the object's foot; the 3D
    Kabsch rotation of :func:`twist_score` also holds the rotation about axes in the table
    plane, which flat correspondences do not determine (a correspondence mirrored in the
    plane is reached by a half-turn about such an axis).
    """
    _check_pair(q1, q2, T_view1_view2)
    check_shape(normal, "3", "normal")
    n = normal.to(q1)
    n = n / n.norm().clamp_min(1e-12)
    a = transform_points(T_view1_view2.to(q1), q2)
    a, b = a - a.mean(0), q1 - q1.mean(0)
    # two unit vectors spanning the plane: e1 from the axis least aligned with n
    k = int(torch.argmin(n.abs()))
    e = torch.zeros(3, dtype=q1.dtype, device=q1.device)
    e[k] = 1.0
    e1 = e - (e @ n) * n
    e1 = e1 / e1.norm()
    e2 = torch.linalg.cross(n, e1)
    E = torch.stack([e1, e2], -1)
    C = (b @ E).T @ (a @ E)
    return torch.rad2deg(torch.atan2(C[1, 0] - C[0, 1], C[0, 0] + C[1, 1]).abs())


def run_checks(
    q1: torch.Tensor,
    q2: torch.Tensor,
    uv2: torch.Tensor,
    T_view1_view2: torch.Tensor,
    K2: torch.Tensor,
    thresholds: CheckThresholds | None = None,
    table_normal: torch.Tensor | None = None,
) -> dict[str, CheckResult]:
    """All six checks on one candidate's correspondences.

    Args:
        q1: ``(M, 3)`` view-1 measured points. q2: ``(M, 3)`` view-2 measured points.
        uv2: ``(M, 2)`` view-2 pixels. T_view1_view2: ``(4, 4)``. K2: ``(3, 3)``.
        thresholds: the thresholds (defaults of :class:`CheckThresholds`).
        table_normal: ``(3,)`` view 1's table normal; with ``twist_max_about_normal`` the
            twist's upper bound is tested on :func:`twist_about_normal_score` (the twist
            result's ``bound_score``).

    Returns:
        ``{name: CheckResult}`` in the order of :data:`CHECK_NAMES`.
    """
    th = thresholds or CheckThresholds()
    _check_pair(q1, q2, T_view1_view2)
    check_shape(uv2, "M 2", "uv2", dims={"M": q1.shape[0]})
    check_shape(K2, "3 3", "K2")
    q1d, q2d = q1.to(torch.float64), q2.to(torch.float64)
    Td, Kd, uvd = T_view1_view2.to(q1d), K2.to(q1d), uv2.to(q1d)
    scores = {
        "offset": offset_score(q1d, uvd, Td, Kd),
        "rotation": rotation_score(q1d, uvd, Td, Kd),
        "scale": scale_score(q1d, q2d, Td),
        "between": between_score(q1d, q2d, Td, th.between_margin),
        "plane_angle": plane_angle_score(q1d, q2d, Td),
        "twist": twist_score(q1d, q2d, Td),
    }
    bound = scores["twist"]
    if th.twist_max_about_normal and table_normal is not None:
        bound = twist_about_normal_score(q1d, q2d, Td, table_normal.to(q1d))
    out = {}
    for name in CHECK_NAMES:
        s = float(scores[name])
        t = float(getattr(th, name))
        ok = math.isfinite(s) and s > t
        b = math.nan
        if name == "twist":
            b = float(bound)
            ok = ok and b < th.twist_max
        out[name] = CheckResult(name, s, t, bool(ok), b)
    return out


__all__ = [
    "CHECK_NAMES",
    "physical_thresholds",
    "CheckThresholds",
    "CheckResult",
    "reproject",
    "offset_score",
    "similarity_2d",
    "rotation_score",
    "triangulate_scales",
    "scale_score",
    "between_score",
    "plane_normal",
    "plane_angle_score",
    "kabsch",
    "twist_score",
    "twist_about_normal_score",
    "run_checks",
]
