"""Reconstruction: the upright-cylinder fit on exact shadows and on a simulated glass."""

from __future__ import annotations

import torch

from torchrecon.geometry.transforms import look_at, se3_inverse, transform_points
from torchrecon.tof.pipeline import detect
from torchrecon.tof.reconstruct import _shadow_errors, _shadow_masks, fit_upright_cylinder

D = torch.float64


def _random_table_points(seed: int, n_points: int, n_centers: int):
    """A camera centre ``C (3,)``, table points ``X (n_points, 2)`` with random shadow labels
    ``(n_points,)`` and candidate centres ``(n_centers, 2)``, seeded."""
    g = torch.Generator().manual_seed(seed)
    C = torch.tensor([0.02, -0.03, 0.5], dtype=D)
    X = torch.rand(n_points, 2, generator=g, dtype=D) * 0.4 + torch.tensor([0.5, -0.2], dtype=D)
    lab = torch.rand(n_points, generator=g) < 0.3
    centers = torch.rand(n_centers, 2, generator=g, dtype=D) * 0.2
    return C, X, lab, centers + torch.tensor([0.6, -0.1], dtype=D)


class TestShadowModel:
    def test_point_behind_the_cylinder_is_shadowed(self):
        C = torch.tensor([0.0, 0.0, 0.5], dtype=D)
        centers = torch.tensor([[0.6, 0.0]], dtype=D)
        X = torch.tensor([[0.7, 0.0], [0.9, 0.0], [0.6, 0.2], [0.5, 0.0]], dtype=D)
        sh = _shadow_masks(
            X, C, centers, torch.tensor([0.04], dtype=D), torch.tensor([0.12], dtype=D)
        )
        # behind (0.7), beyond the shadow's far end (0.9 > 0.64 * 0.5 / 0.38), beside, in front
        assert sh[0].tolist() == [True, False, False, False]

    def test_grid_errors_equal_the_per_hypothesis_masks(self):
        """The factored grid evaluation counts the same disagreements as the closed-form
        masks of every (centre, radius, height) hypothesis, chunked or not."""
        C, X, lab, centers = _random_table_points(seed=0, n_points=700, n_centers=13)
        R = torch.linspace(0.015, 0.07, 4, dtype=D)
        h = torch.linspace(0.03, 0.3, 5, dtype=D)
        cc, rr, hh = torch.meshgrid(
            torch.arange(13), torch.arange(4), torch.arange(5), indexing="ij"
        )
        masks = _shadow_masks(X, C, centers[cc.reshape(-1)], R[rr.reshape(-1)], h[hh.reshape(-1)])
        want = (masks != lab[None]).sum(-1).reshape(13, 4, 5).to(D)
        assert bool(masks.any()) and not bool(masks.all())
        assert torch.equal(_shadow_errors(X, lab, C, centers, R, h), want)
        assert torch.equal(_shadow_errors(X, lab, C, centers, R, h, max_elements=3000), want)

    def test_grid_errors_of_lifted_solids_on_a_stem_equal_the_masks(self):
        """With bottoms and a stem, the grid counts the disagreements of the union of the
        lifted solid's mask (between bottom and top) and the stem's (below the bottom)."""
        C, X, lab, centers = _random_table_points(seed=1, n_points=600, n_centers=7)
        R = torch.linspace(0.015, 0.07, 3, dtype=D)
        h = torch.tensor([0.12, 0.16, 0.19], dtype=D)
        b = torch.tensor([0.0, 0.06, 0.10], dtype=D)
        stem = 0.005
        cc, rr, hh = torch.meshgrid(
            torch.arange(7), torch.arange(3), torch.arange(3), indexing="ij"
        )
        ci, ri, hi = cc.reshape(-1), rr.reshape(-1), hh.reshape(-1)
        solid = _shadow_masks(X, C, centers[ci], R[ri], h[hi], b[hi])
        stems = _shadow_masks(X, C, centers[ci], torch.full_like(R[ri], stem), b[hi])
        masks = solid | (stems & (b[hi] > 0)[:, None])
        want = (masks != lab[None]).sum(-1).reshape(7, 3, 3).to(D)
        assert bool(masks.any()) and not bool(masks.all())
        assert int((masks != solid).sum()) > 0  # the stem adds shadowed points
        got = _shadow_errors(X, lab, C, centers, R, h, b=b, stem=stem)
        assert torch.equal(got, want)


def _two_view_shadows(true_c, label_fn, reach=0.45, every=5):
    """Rays and shadow labels of two 176 x 144 cameras looking at the table (z = 0) from 0.5 m
    high, for ``label_fn(X (P, 2), C (3,)) -> (P,) bool``, kept within ``reach`` m of ``true_c``
    at every ``every``-th pixel; the table plane and the view-1 frame."""
    tgt = torch.tensor([0.75, 0.0, 0.0], dtype=D)
    T1 = look_at(torch.tensor([0.1, 0.0, 0.5], dtype=D), tgt)
    T2 = look_at(torch.tensor([0.1, 0.25, 0.5], dtype=D), tgt)
    K = torch.tensor([[250.0, 0, 87.5], [0, 250.0, 71.5], [0, 0, 1]], dtype=D)
    v, u = torch.meshgrid(torch.arange(144, dtype=D), torch.arange(176, dtype=D), indexing="ij")
    pix = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(144 * 176, dtype=D)], -1)
    T_c1_w = se3_inverse(T1)
    rays, labels = [], []
    for T in (T1, T2):
        d_cam = pix @ torch.linalg.inv(K).T
        d_w = d_cam @ T[:3, :3].T
        c = T[:3, 3]
        t = -c[2] / d_w[:, 2]
        X = c[:2] + t[:, None] * d_w[:, :2]
        lab = label_fn(X, c)
        near = ((X - true_c).norm(dim=-1) < reach) & (torch.arange(X.shape[0]) % every == 0)
        T_c1_c = T_c1_w @ T
        rays.append((T_c1_c[:3, 3], d_cam[near] @ T_c1_c[:3, :3].T))
        labels.append(lab[near])
    n1 = T_c1_w[:3, :3] @ torch.tensor([0.0, 0.0, 1.0], dtype=D)
    return rays, labels, n1, T_c1_w[:3, 3], T1, T_c1_w


class TestFitUprightCylinder:
    def test_a_wine_glass_bowl_is_found_lifted_and_not_standing(self):
        """A wine glass's bowl (R 3.8 cm, 9-17 cm above the table) on a 4.5 mm stem: its
        shadows fall behind the glass. The standing fit puts the grasp cylinder's centre more
        than 5 cm from the glass's (centroid at half its height), the lifted fit within 1 cm,
        with the bowl's radius, top and bottom."""
        true_c, R, top, bot, stem = torch.tensor([0.74, -0.03], dtype=D), 0.038, 0.17, 0.09, 0.0045

        def shadow(X, c):
            one = true_c[None]
            return (
                _shadow_masks(X, c, one, torch.tensor([R], dtype=D), torch.tensor([top], dtype=D),
                              torch.tensor([bot], dtype=D))[0]
                | _shadow_masks(X, c, one, torch.tensor([stem], dtype=D),
                                torch.tensor([bot], dtype=D))[0]
            )  # fmt: skip

        rays, labels, n1, c1, T1, T_c1_w = _two_view_shadows(true_c, shadow)
        # started where the centroid rays would meet: inside the bowl
        init = transform_points(T_c1_w, torch.tensor([[0.75, -0.02, 0.13]], dtype=D))[0]
        want = torch.tensor([0.74, -0.03, top / 2], dtype=D)
        standing = fit_upright_cylinder(rays, labels, n1, c1, init)
        lifted = fit_upright_cylinder(rays, labels, n1, c1, init, lifted=True)
        err_s = float((transform_points(T1, standing.center[None])[0] - want).norm())
        err_l = float((transform_points(T1, lifted.center[None])[0] - want).norm())
        assert err_s > 0.05, err_s
        assert err_l < 0.01, err_l
        assert abs(lifted.radius - R) < 0.004
        assert abs(lifted.height - top) < 0.01
        assert abs(lifted.bottom - bot) < 0.015
        assert lifted.fit_error < standing.fit_error - 0.05

    def test_a_standing_glass_stays_standing_when_lifted_solids_are_searched(self):
        """A drinking glass standing on the table: the lifted search returns it standing
        (bottom 0) at its place."""
        true_c, R, h = torch.tensor([0.74, -0.03], dtype=D), 0.036, 0.115

        def shadow(X, c):
            return _shadow_masks(
                X, c, true_c[None], torch.tensor([R], dtype=D), torch.tensor([h], dtype=D)
            )[0]

        rays, labels, n1, c1, T1, T_c1_w = _two_view_shadows(true_c, shadow)
        init = transform_points(T_c1_w, torch.tensor([[0.76, -0.01, 0.05]], dtype=D))[0]
        cyl = fit_upright_cylinder(rays, labels, n1, c1, init, lifted=True)
        centre_w = transform_points(T1, cyl.center[None])[0]
        assert cyl.bottom == 0.0
        assert float((centre_w[:2] - true_c).norm()) < 0.004
        assert abs(cyl.height - h) < 0.006

    def test_recovers_a_known_cylinder_from_two_exact_shadows(self):
        """Shadows rendered with the closed-form model; the fit must find the cylinder again."""
        true_c, R, h = torch.tensor([0.74, -0.03], dtype=D), 0.036, 0.115

        def shadow(X, c):
            return _shadow_masks(
                X, c, true_c[None], torch.tensor([R], dtype=D), torch.tensor([h], dtype=D)
            )[0]

        rays, labels, n1, c1, T1, T_c1_w = _two_view_shadows(true_c, shadow, reach=0.3, every=3)
        init = transform_points(T_c1_w, torch.tensor([[0.76, -0.01, 0.05]], dtype=D))[0]
        cyl = fit_upright_cylinder(rays, labels, n1, c1, init)
        centre_w = transform_points(T1, cyl.center[None])[0]
        assert float((centre_w[:2] - true_c).norm()) < 0.004
        assert abs(cyl.height - h) < 0.006
        assert abs(cyl.radius - R) < 0.003
        assert abs(float(centre_w[2]) - h / 2) < 0.004


class TestSimulatedGlass:
    def test_detect_and_reconstruct(self, glass_pair):
        """A simulated glass (noise on): centroid within 1.5 cm, height within 2 cm (the targets)."""
        res = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"])
        truth = glass_pair["g1"].object_id == 0
        hits = [
            d
            for d in res.transparent
            if float((d.region & truth).sum()) > 0.5 * float(d.region.sum())
        ]
        assert hits, [(d.verdict, d.stage) for d in res.detections]
        glass = glass_pair["scene"].objects[0]
        gt = transform_points(se3_inverse(glass_pair["T1"]), torch.tensor([glass.centroid]))[0]
        cyl = hits[0].cylinder
        assert float((cyl.center.float() - gt).norm()) < 0.015
        assert abs(cyl.height - glass.height) < 0.02
        # the blob (the paper's construction) lies in front of the shadow, toward the cameras,
        # near the object: observed about 8 cm from the centroid, biased toward camera 2
        blob = hits[0].points
        assert blob.shape[0] > 50
        shadow = glass_pair["f1"].points[hits[0].region & glass_pair["f1"].valid]
        assert float(blob[:, 2].median()) < float(shadow[:, 2].median())
        assert float((blob.median(0).values - gt).norm()) < 0.1
        # the patch is not transparent
        patch = glass_pair["g1"].object_id == 1
        assert not any(
            float((d.region & patch).sum()) > 0.5 * float(d.region.sum()) for d in res.transparent
        )


def test_a_simulated_wine_glass_is_placed_by_its_lifted_bowl():
    """A wine glass (bowl 9-17 cm above the table on a 4.5 mm stem) rendered by the virtual
    lab: the standing cylinder explains its shadows badly (fit error 0.29 measured) and lands
    1.6 cm from the glass's centre, the lifted solid (``reconstruct.lift_solid``) explains them
    (0.03) with the bowl's bottom, and lands within 0.5 cm (0.2 measured). The accepted
    detections are the same: only the reported cylinder moves."""
    from dataclasses import replace

    from torchrecon.sim.tof import Table, ToFScene, robot_views, wine_glass
    from torchrecon.tof.pipeline import default_config_path, load_config

    glass = wine_glass((0.74, -0.03), bowl_radius=0.038, height=0.17)
    stem_top = 0.17 - 0.08
    scene = ToFScene(table=Table(albedo=0.7), objects=[glass])
    T1, T2 = robot_views(target=(0.75, 0.0, 0.0), distance=0.62, height=0.5, lateral=0.25)
    f1, f2, P, _, _ = scene.render_pair(T1, T2, seed=3)
    gt = transform_points(se3_inverse(T1), torch.tensor([glass.centroid], dtype=T1.dtype))[0]
    cfg = load_config(default_config_path())
    out = {}
    for lift in (False, True):
        c = replace(cfg, reconstruct=replace(cfg.reconstruct, lift_solid=lift))
        res = detect(f1, f2, P, c)
        out[lift] = [d for d in res.detections if d.verdict == "transparent"]
    assert len(out[False]) == len(out[True]) == 1
    standing, lifted = out[False][0].cylinder, out[True][0].cylinder
    err_s = float((standing.center.double() - gt.double()).norm())
    err_l = float((lifted.center.double() - gt.double()).norm())
    assert standing.bottom == 0.0 and err_s > 0.012, err_s
    assert err_l < 0.005, err_l
    assert abs(lifted.bottom - stem_top) < 0.01
    assert abs(lifted.height - glass.height) < 0.01
    assert lifted.fit_error < standing.fit_error - 0.2
    assert torch.equal(out[False][0].region, out[True][0].region)
