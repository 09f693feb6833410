"""Reconstruction: the upright-cylinder fit on exact shadows and on a simulated glass."""

from __future__ import annotations

import torch

from torchrecon.geometry.transforms import look_at, se3_inverse, transform_points
from torchrecon.tof.pipeline import detect
from torchrecon.tof.reconstruct import _shadow_errors, _shadow_masks, fit_upright_cylinder

D = torch.float64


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
        g = torch.Generator().manual_seed(0)
        C = torch.tensor([0.02, -0.03, 0.5], dtype=D)
        X = torch.rand(700, 2, generator=g, dtype=D) * 0.4 + torch.tensor([0.5, -0.2], dtype=D)
        lab = torch.rand(700, generator=g) < 0.3
        centers = torch.rand(13, 2, generator=g, dtype=D) * 0.2 + torch.tensor([0.6, -0.1], dtype=D)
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


class TestFitUprightCylinder:
    def test_recovers_a_known_cylinder_from_two_exact_shadows(self):
        """Shadows rendered with the closed-form model; the fit must find the cylinder again."""
        tgt = torch.tensor([0.75, 0.0, 0.0], dtype=D)
        T1 = look_at(torch.tensor([0.1, 0.0, 0.5], dtype=D), tgt)
        T2 = look_at(torch.tensor([0.1, 0.25, 0.5], dtype=D), tgt)
        true_c, R, h = torch.tensor([0.74, -0.03], dtype=D), 0.036, 0.115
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
            lab = _shadow_masks(
                X, c, true_c[None], torch.tensor([R], dtype=D), torch.tensor([h], dtype=D)
            )[0]
            near = ((X - true_c).norm(dim=-1) < 0.3) & (torch.arange(X.shape[0]) % 3 == 0)
            T_c1_c = T_c1_w @ T
            rays.append((T_c1_c[:3, 3], d_cam[near] @ T_c1_c[:3, :3].T))
            labels.append(lab[near])
        n1 = T_c1_w[:3, :3] @ torch.tensor([0.0, 0.0, 1.0], dtype=D)
        c1 = T_c1_w[:3, 3]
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
