"""The full-model benchmark: visual hull vs final model per shape, stage, time and memory.

    python tools/bench_fullmodel.py --quick            # 24 views of 48 x 48, 48^3 grid, 1 pair
    python tools/bench_fullmodel.py                    # 72 views of 256 x 256, 128^3, 4 pairs
    python tools/bench_fullmodel.py --quick --points ideal pnc --out bench.json --plot bench.png
    python tools/bench_fullmodel.py --quick --shapes dish --save runs/   # keep the loop's model
    python tools/bench_fullmodel.py --remesh runs/dish_0.0_pnc.pt --mesh-k 8 16 --mesh-methods poisson implicit

Shapes: the virtual lab's turntable scenes (``simulate_turntable``: dish, saddle, ring, figurine
concave, convex, and the thin-walled bowl, whose rays through the hollow cross four interfaces,
outside the two-refraction method's assumption; ``--source lab``, the default where ``torchrecon.fullmodel.simulated`` exists)
or the implicit shapes of ``tests/fullmodel/synthetic.py`` (``--source implicit``: ``bowl`` and
``dent`` concave, ``sphere`` convex), each with exact and 0.5 monitor-pixel noisy
correspondences. ``--points pnc`` runs the whole pipeline (the surface stage on the pairs);
``--points ideal`` gives the loop the exact front points of the same pairs' valid pixels instead
(what a perfect surface stage would give; in the virtual lab only the pixels whose rays cross
exactly two interfaces, what a two-refraction method can see), which separates the surface
stage's error from the rest. Prints one table (figure, value, target) and writes JSON with ``--out``; ``--plot``
draws hull vs final Chamfer per shape (matplotlib, skipped when it is not installed).

``--save DIR`` writes per row ``DIR/<shape>_<noise>_<points>.pt``: the loop's model (the moved
hull mesh's vertices, vertex normals and faces), the hull (occupancy and grid), the pairs' oriented
points (as the loop used them, and where the gated smoothing acted also as the pairs stage gave
them, ``pair_points_raw``, which ``--points-of`` starts from) and the ground-truth mesh. ``--remesh FILE...`` then runs only the mesh step on such a
file for every combination of ``--mesh-methods``, ``--mesh-k`` (the implicit's neighbours),
``--poisson-depth``, ``--trim-margin``, ``--mesh-normals`` (``pca``: the points' tangent
planes oriented by the hull's start normals, the default; ``given``: the moved model's vertex
normals, as before) and ``--normal-k`` (and ``--unseen-hull VOXELS...``: the loop's model first held toward the hull
where no pair point is that near, ``pipeline.hold_unseen``; 0: not held), and prints the Chamfer distance of each to the truth
(seconds instead of the whole pipeline's minutes at 256 x 256).

``--pair-depths`` solves one pair of a virtual-lab shape (``--pair K`` of ``--pairs``) with the
pairs' settings changed by each ``--variant`` (``key=value,...`` of ``PNCConfig``; ``start=truth``
starts from the true depth maps, ``start=hull`` from the hull's) and compares both depth maps
with the true first-hit depths per pixel (trimesh ray casting on the ground truth; the pixels
whose rays cross two interfaces): the median signed error (+: behind the true surface, inside)
over all pixels, within 3 px of the silhouette's edge, and inside that, per view:

    python tools/bench_fullmodel.py --pair-depths --shapes dish --views 72 --size 128 \
        --resolution 96 --pairs 2 --variant "" denoise_window=0 "estimate_ior=0,ior_init=1.5" \
        "denoise_window=0,estimate_ior=0,ior_init=1.5,start=truth"

``--extra-pairs N`` solves N pairs more after the ``--pairs`` ones, with the index fixed at
the median of theirs (``pairs.extra_pairs``). ``--regions`` splits the final mesh's and the
hull's Chamfer over the true surface (seen by a kept pair point within a voxel or not; side or
cap: the normal within 45 degrees of the turntable axis; ``fullmodel.regions``), and
``--regions-of FILE...`` does it for rows saved by ``--save``. ``--unseen-hull VOXELS`` sets
the pipeline's ``unseen_hull`` (the loop's model held on the hull where no pair point is near,
before the mesh step); ``--unseen-max-move VOXELS`` keeps the vertices the loop moved farther
than that (``unseen_hull_max_move``; with ``--remesh`` one run per value), and
``--unseen-move-depth VOXELS`` lets that rule act only among deep pair points
(``unseen_hull_move_depth``). For each of the three, not given leaves the pipeline's default
and 0 is off (``unseen_overrides``).

``--points-of FILE...`` runs the outer loop and the mesh step again on the pair points of rows
saved by ``--save`` (the capture simulated again), once per ``--loop-set "key=value,..."``
(``FullModelSettings`` overrides, e.g. ``refraction_step=false`` or ``unseen_hull=1``), so a
change to the loop or the mesh is measured without solving the pairs again:

    python tools/bench_fullmodel.py --points-of runs/ring_0.0_pnc.pt --rounds 1 --threads 1 \
        --loop-set "" "unseen_hull=1" --regions

``--pairs-of FILE...`` prints each pair's kept points against the truth (median, p90, the
share beyond 1 mm) for rows saved by ``--save``. ``--extra-max-rejected SHARE`` drops an extra pair whose share of solved points rejected by
the residual filter and the hull margin is above SHARE (``pairs.extra_max_rejected``; each
pair's share is printed with its counts); ``--extra-rejected-ratio R`` one whose share is above
R times the estimated pairs' pooled share (``pairs.extra_rejected_ratio``) and above
``--extra-rejected-floor`` (``pairs.extra_rejected_floor``, 0.1). ``--extra-rejected-excess F`` one whose
excess share ``(share - b) / (1 - b)`` over the estimated pairs' pooled share ``b`` is above F
(``pairs.extra_rejected_excess``); ``--decisions-of ROW.json...`` prints what each test decides
on a row's recorded counts. ``--line-recentre M`` looks each consolidation cluster up again M
times around its median depth (``consolidate.line_recentre``); ``--line-radius-min S`` and
``--n-data N`` widen each cluster's cylinder to S sample spacings and take up to N points
(``consolidate.line_radius_min``, ``consolidate.n_data``). With ``--points-of``, ``--drop-pairs K...`` leaves out
the saved points of pairs ``K`` (their order in the row: the estimated pairs, then the extra
ones) before the loop, which is what that test does to a saved row whose printed shares say so:

    python tools/bench_fullmodel.py --points-of runs/dish_0.0_pnc.pt --drop-pairs 3 4 \
        --loop-set "unseen_hull=1" --rounds 1 --threads 1 --regions

``--robust-scale S`` sets the pairs' ``PNCConfig.robust_scale`` (the robust PNC term; 0: the
plain mean; the pairs' default is 1e-4). ``--hull-offset VOXELS`` sets the pairs' ``hull_offset``
(a view whose points lie outside the hull by a larger median is moved inward; negative: off);
``--hull-offset-extra VOXELS`` the trigger of that move for the extra pairs' views
(``hull_offset_extra``).
``--surface-config PATH`` lays a surface-stage preset over the pairs' schedule
(``pairs.preset_pnc``; e.g. ``configs/surface/converged.yaml``, fitted to the pairs' two levels).

Targets (issue 11): final Chamfer <= 50 % of the hull's on every concave shape with exact
correspondences, <= 70 % with noisy ones, never worse than the hull on the convex one; <= 10
minutes and <= 8 GB per object.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def peak_gb() -> float:
    """Peak resident memory of this process so far (GB; Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


IMPLICIT = "implicit (tests/fullmodel/synthetic.py)"


def lab_available() -> bool:
    try:
        import torchrecon.fullmodel.simulated  # noqa: F401
    except ImportError:
        return False
    return True


def load_shape(name: str, n_views: int, size: int, noise_px: float, source: str):
    """``(views, truth mesh, concave, source, two_refraction)``: the last is the share of the
    valid correspondences whose rays cross exactly two interfaces (virtual lab only, else
    None)."""
    if source == "lab":
        from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

        sim = simulate_turntable(
            str(turntable_scene_path(name)), n_views=n_views, size=size, noise_px=noise_px, seed=0
        )
        valid = torch.stack([c.valid for c in sim.views.correspondences])
        n = sim.n_interfaces[valid]
        two = float((n == 2).float().mean()) if n.numel() else float("nan")
        _LAB[id(sim.views)] = sim
        return sim.views, sim.mesh, name != "convex", "virtual lab", two
    from tests.fullmodel.synthetic import CONCAVE, synthetic_turntable

    st = synthetic_turntable(name, n_views=n_views, size=size, noise_px=noise_px)
    return st.views, st.mesh, name in CONCAVE, IMPLICIT, None


_LAB: dict[int, object] = {}  # views -> the virtual lab's SimulatedTurntable


def lab_ideal_points(sim, n_pairs: int):
    """A perfect two-refraction surface stage on a virtual-lab capture: for both views of each
    pair, the first hit on the true mesh of the camera ray of every pixel whose correspondence
    is valid and whose ray crossed exactly two interfaces (what the method can see), with the
    true face normal there (trimesh ray casting)."""
    import numpy as np

    from torchrecon.fullmodel.pairs import PairPoints, select_pairs

    views = sim.views
    angles = [float(c.turntable_angle) for c in views.correspondences]
    pairs = select_pairs(angles, n_pairs)
    mesh = sim.mesh
    o_all, d_all = views.cameras.pixel_rays()  # (V, H, W, 1, 3), object frame
    P, N, K = [], [], []
    for k, (a, b) in enumerate(pairs):
        for v in (a, b):
            sel = views.correspondences[v].valid & (sim.n_interfaces[v] == 2)
            o = o_all[v, :, :, 0][sel].numpy()
            d = d_all[v, :, :, 0][sel].numpy()
            loc, ray, tri = mesh.ray.intersects_location(o, d, multiple_hits=False)
            keep = np.zeros(len(o), dtype=bool)
            keep[ray] = True
            pts = np.zeros((len(o), 3))
            nrm = np.zeros((len(o), 3))
            pts[ray] = loc
            nrm[ray] = mesh.face_normals[tri]
            P.append(torch.from_numpy(pts[keep]))
            N.append(torch.from_numpy(nrm[keep]))
            K.append(torch.full((int(keep.sum()),), k, dtype=torch.int64))
    return PairPoints(
        torch.cat(P), torch.cat(N), torch.cat(K), pairs, [float(sim.ior)] * len(pairs)
    )


def ideal_points(name: str, views, n_pairs: int, size: int):
    """The exact front points and normals of the pairs' valid pixels (a perfect surface stage)."""
    if id(views) in _LAB:
        return lab_ideal_points(_LAB[id(views)], n_pairs)
    from tests.fullmodel.synthetic import SHAPES
    from torchrecon.fullmodel.pairs import PairPoints, select_pairs
    from torchrecon.surface.synthetic import SyntheticRig, trace_view

    angles = [float(c.turntable_angle) for c in views.correspondences]
    pairs = select_pairs(angles, n_pairs)
    rig = SyntheticRig(width=size, height=size)
    shape = SHAPES[name]()
    P, N, K = [], [], []
    for k, (a, b) in enumerate(pairs):
        for v in (a, b):
            g = trace_view(shape, rig, 1.5, angles[v])
            P.append(g.front_point[g.valid])
            N.append(g.front_normal[g.valid])
            K.append(torch.full((int(g.valid.sum()),), k, dtype=torch.int64))
    return PairPoints(torch.cat(P), torch.cat(N), torch.cat(K), pairs, [1.5] * len(pairs))


def save_model(res, truth, path: Path, axis=None) -> None:
    """The loop's model, the final mesh, the hull, the pairs' points, the turntable axis and the
    truth of one row (``--save``)."""
    import numpy as np

    from torchrecon.fileio import atomic_write_bytes
    from torchrecon.fullmodel.refraction import vertex_normals

    x = torch.as_tensor(np.asarray(res.model.vertices), dtype=torch.float64)
    f = torch.as_tensor(np.asarray(res.model.faces), dtype=torch.int64)
    g = res.hull.grid
    doc = {
        "vertices": x,
        "normals": vertex_normals(x, f),
        "faces": f,
        "hull_occupancy": res.hull.occupancy.detach().cpu(),
        "hull_iou": res.hull.iou.detach().cpu(),
        "grid": {"origin": list(g.origin), "voxel_size": g.voxel_size, "shape": list(g.shape)},
        "truth_vertices": torch.as_tensor(np.asarray(truth.vertices)),
        "truth_faces": torch.as_tensor(np.asarray(truth.faces)),
        "pair_points": None if res.pairs is None else res.pairs.points.detach().cpu(),
        "pair_normals": None if res.pairs is None else res.pairs.normals.detach().cpu(),
        "pair_index": None if res.pairs is None else res.pairs.pair.detach().cpu(),
        "pair_ior": None if res.pairs is None else [float(x) for x in res.pairs.ior],
        "pair_views": None if res.pairs is None else [list(p) for p in res.pairs.pairs],
        # the pair points before the gated smoothing (``denoise``; None where it did not act):
        # --points-of runs the loop from these, so the gate and the hull clip see them again
        "pair_points_raw": None
        if res.pairs_raw is None or res.pairs_raw is res.pairs
        else res.pairs_raw.points.detach().cpu(),
        "final_vertices": torch.as_tensor(np.asarray(res.mesh.vertices)),
        "final_faces": torch.as_tensor(np.asarray(res.mesh.faces)),
        "axis_dir": axis,
    }
    import io

    buf = io.BytesIO()
    torch.save(doc, buf)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())


def views_axis(views):
    """The turntable axis's direction in the object frame, ``(3,)`` float64: the views'
    ``axis_dir`` when the correspondences carry it, else the normal of the plane of the camera
    centres (which circle the axis)."""
    import numpy as np

    for c in views.correspondences or []:
        if c is not None and getattr(c, "axis_dir", None) is not None:
            return np.asarray(c.axis_dir.detach().cpu(), dtype=np.float64)
    T = views.T_world_cam.detach().cpu().double().numpy()
    c = T[:, :3, 3] - T[:, :3, 3].mean(0)
    return np.linalg.svd(c)[2][-1]


def region_split(final, hull_mesh, truth, points, axis, voxel, n_samples):
    """``{"final", "hull"}``: :func:`torchrecon.fullmodel.regions.region_errors` of the final
    mesh and of the hull, seen = within one voxel of a kept pair point."""
    from torchrecon.fullmodel.regions import region_errors

    pts = None if points is None else points.detach().cpu().double().numpy()
    return {
        k: region_errors(m, truth, pts, axis, voxel, n_samples=n_samples)
        for k, m in (("final", final), ("hull", hull_mesh))
    }


def print_regions(split) -> None:
    from torchrecon.fullmodel.regions import REGIONS, format_regions

    print(format_regions("regions of the final mesh", split["final"]), flush=True)
    print(format_regions("regions of the hull", split["hull"]), flush=True)
    cells = []
    for name in REGIONS:
        f, h = split["final"]["regions"][name], split["hull"]["regions"][name]
        cells.append(f"{name} {f['chamfer_mm']:.3f} of {h['chamfer_mm']:.3f} mm")
    print("    final / hull per region: " + ", ".join(cells), flush=True)


def load_saved_row(fn):
    """A row written by ``--save``: its dict, the voxel grid, the visual hull and the true mesh."""
    import trimesh

    from torchrecon.fullmodel.hull import VisualHull, VoxelGrid

    d = torch.load(fn, weights_only=False)
    g = d["grid"]
    grid = VoxelGrid(tuple(g["origin"]), float(g["voxel_size"]), tuple(g["shape"]))
    hull = VisualHull(d["hull_occupancy"], grid, d["hull_iou"])
    truth = trimesh.Trimesh(d["truth_vertices"].numpy(), d["truth_faces"].numpy())
    return d, grid, hull, truth


def pairs_of_saved(args) -> None:
    """``--pairs-of FILE...``: per pair of a row saved by ``--save``, its kept points against the
    truth (the distance to the nearest of 400,000 area-uniform samples of the true surface, so
    about 0.1 mm is the floor of the median; signed along the sample's normal, + outside)."""
    import numpy as np
    from scipy.spatial import cKDTree

    for fn in args.pairs_of:
        d, _, _, truth = load_saved_row(fn)
        if d.get("pair_points") is None:
            raise SystemExit(f"{fn}: expected the pairs' points in the file, found none")
        p = d["pair_points"].double().numpy()
        k = d["pair_index"].numpy()
        q, fi = truth.sample(400000, return_index=True, seed=0)
        dist, nn = cKDTree(q).query(p)
        sd = ((p - q[nn]) * truth.face_normals[fi[nn]]).sum(-1)
        print(f"{fn}: {p.shape[0]} kept pair points", flush=True)
        for j in np.unique(k):
            m = k == j
            a = 1e3 * dist[m]
            print(f"  pair {j}: {int(m.sum())} points, median {np.median(a):.3f} mm, p90 "
                  f"{np.percentile(a, 90):.3f} mm, > 1 mm {100 * (a > 1).mean():.1f} %, signed "
                  f"median {1e3 * np.median(sd[m]):+.3f} mm", flush=True)  # fmt: skip


def regions_of_saved(args) -> None:
    """``--regions-of FILE...``: the region split of rows saved by ``--save`` (the saved final
    mesh; a file without one, from before, gets the mesh step again with the default
    settings, as ``--remesh`` does)."""
    import numpy as np
    import trimesh

    from torchrecon.eval import mesh_errors
    from torchrecon.fullmodel.mesh import MeshSettings, final_mesh

    for fn in args.regions_of:
        d, grid, hull, truth = load_saved_row(fn)
        if d.get("final_vertices") is not None:
            final = trimesh.Trimesh(d["final_vertices"].numpy(), d["final_faces"].numpy(),
                                    process=False)  # fmt: skip
            how = "the saved final mesh"
        else:
            from torchrecon.fullmodel.refraction import vertex_normals

            hm = hull.mesh()
            orient = None
            if len(hm.vertices) == len(d["vertices"]):
                orient = vertex_normals(torch.as_tensor(hm.vertices), d["faces"])
            final, _ = final_mesh(d["vertices"], d["normals"], hull, MeshSettings(), orient=orient)
            how = "the mesh step again (default settings)"
        axis = d.get("axis_dir")
        axis = np.array([0.0, 0.0, 1.0]) if axis is None else np.asarray(axis, dtype=np.float64)
        e = mesh_errors(final, truth, n_samples=args.samples)
        print(f"{fn}: final mesh from {how}: Chamfer {e.chamfer_mm:.3f} mm; turntable axis "
              f"{np.round(axis, 3).tolist()}, seen = within {1e3 * grid.voxel_size:.2f} mm "
              f"(one voxel) of a pair point", flush=True)  # fmt: skip
        split = region_split(final, hull.mesh(), truth, d.get("pair_points"), axis,
                             float(grid.voxel_size), args.samples)  # fmt: skip
        print_regions(split)
        if args.out:
            Path(args.out).write_text(json.dumps({"file": str(fn), **split}, indent=1))


def remesh(args) -> None:
    """The mesh step alone on files written by ``--save``, for every setting asked for."""
    import itertools

    import trimesh

    from torchrecon.eval import mesh_errors
    from torchrecon.fullmodel.mesh import MeshSettings, final_mesh

    for fn in args.remesh:
        d, grid, hull, truth = load_saved_row(fn)
        model = trimesh.Trimesh(d["vertices"].numpy(), d["faces"].numpy(), process=False)
        e_model = mesh_errors(model, truth, n_samples=args.samples)
        e_hull = mesh_errors(hull.mesh(), truth, n_samples=args.samples)
        print(
            f"{fn}: hull {e_hull.chamfer_mm:.3f} mm, the loop's model {e_model.chamfer_mm:.3f} mm",
            flush=True,
        )
        hm = hull.mesh()  # the start model: the loop moved its vertices, kept its faces
        orient = None
        from torchrecon.fullmodel.refraction import vertex_normals

        if len(hm.vertices) == len(d["vertices"]):
            orient = vertex_normals(torch.as_tensor(hm.vertices), d["faces"])
        for held, mm, method, k, depth, margin, nrm, nk in itertools.product(
            args.unseen_hull, args.unseen_max_move, args.mesh_methods, args.mesh_k,
            args.poisson_depth, args.trim_margin, args.mesh_normals, args.normal_k,
        ):  # fmt: skip
            verts, vnormals, htag = d["vertices"], d["normals"], ""
            if not (held is not None and held > 0) and mm != args.unseen_max_move[0]:
                continue  # the move limit is the hold's
            if held is not None and held > 0:  # the loop's model held toward the hull
                from torchrecon.fullmodel.pipeline import hold_unseen

                if orient is None or d.get("pair_points") is None:
                    raise SystemExit(f"{fn}: --unseen-hull needs the hull's vertices and points")
                gate = {}
                if mm and args.unseen_move_depth:  # the move rule only where the points lie deep
                    from torchrecon.fullmodel.mesh import hull_signed_distance, sample_volume

                    sdh = hull_signed_distance(hull).to(d["vertices"])
                    gate = {
                        "data_depth": -sample_volume(sdh, grid, d["pair_points"].to(sdh)),
                        "min_depth": args.unseen_move_depth * float(grid.voxel_size),
                    }
                verts, w = hold_unseen(
                    d["vertices"], torch.as_tensor(hm.vertices, dtype=d["vertices"].dtype),
                    d["pair_points"].to(d["vertices"]), held * float(grid.voxel_size),
                    None if not mm else mm * float(grid.voxel_size), **gate,
                )  # fmt: skip
                vnormals = vertex_normals(verts, d["faces"])
                e_held = mesh_errors(
                    trimesh.Trimesh(verts.numpy(), d["faces"].numpy(), process=False), truth,
                    n_samples=args.samples,
                )  # fmt: skip
                mtag = f", moves above {mm:g} voxel kept" if mm else ""
                if gate:
                    mtag += f" where the points lie {args.unseen_move_depth:g} voxel deep"
                htag = (f"unseen held {held:g} voxel{mtag} ({int((w < 1).sum())} of {len(w)} "
                        f"vertices; the model {e_held.chamfer_mm:.3f} mm), ")  # fmt: skip
            if method == "poisson" and k != args.mesh_k[0]:
                continue  # k is the implicit's
            if method == "implicit" and depth != args.poisson_depth[0]:
                continue  # depth is Poisson's
            if nrm == "given" and nk != args.normal_k[0]:
                continue  # normal_k is pca's
            ms = MeshSettings(
                method=method, k=k, depth=depth, trim_margin=margin, normals=nrm, normal_k=nk
            )
            t0 = time.process_time()
            mesh, rec = final_mesh(verts, vnormals, hull, ms, orient=orient)
            cpu = time.process_time() - t0
            e = mesh_errors(mesh, truth, n_samples=args.samples)
            tag = f"k {k}" if method == "implicit" else f"depth {depth}"
            ntag = f"pca {nk}" if nrm == "pca" else "given"
            print(
                f"    {htag}{method:<8} {tag:<8} normals {ntag:<7} trim margin {margin:g}: "
                f"Chamfer {e.chamfer_mm:.3f} mm "
                f"({100 * e.chamfer_mm / e_hull.chamfer_mm:.0f} % of the hull), Hausdorff "
                f"{e.hausdorff_mm:.2f} mm, {rec['faces']} faces, fallback {rec['fallback']}, "
                f"{cpu:.1f} s CPU",
                flush=True,
            )
            if args.regions:
                axis = d.get("axis_dir")
                axis = [0.0, 0.0, 1.0] if axis is None else axis
                import numpy as np

                print_regions(region_split(
                    mesh, hm, truth, d.get("pair_points"), np.asarray(axis, dtype=np.float64),
                    float(grid.voxel_size), args.samples,
                ))  # fmt: skip


def decisions_of(args) -> None:
    """``--decisions-of JSON...``: per row of benchmark JSON files, the estimated pairs' pooled
    rejected share and, per extra pair, its share, its excess share and what the ratio test
    (``--extra-rejected-ratio``, default 3, with ``--extra-rejected-floor``, default 0.1) and the
    excess test (``--extra-rejected-excess``, default 0.21) decide, from the recorded counts."""
    from torchrecon.fullmodel.pairs import excess_share, rejected_share

    ratio = 3.0 if args.extra_rejected_ratio is None else args.extra_rejected_ratio
    floor = 0.1 if args.extra_rejected_floor is None else args.extra_rejected_floor
    exc = 0.21 if args.extra_rejected_excess is None else args.extra_rejected_excess
    for fn in args.decisions_of:
        for row in json.loads(Path(fn).read_text())["rows"]:
            pairs = row.get("pairs") or []
            est = [p for p in pairs if not p.get("extra") and "dropped_residual" in p]
            base = rejected_share({
                key: sum(int(p[key]) for p in est)
                for key in ("points", "dropped_residual", "dropped_outside_hull")
            })  # fmt: skip
            print(f"{fn}: {row['shape']} {row['noise_px']:g} px: the estimated pairs' pooled "
                  f"share {100 * base:.1f} %", flush=True)  # fmt: skip
            for p in pairs:
                if not p.get("extra") or "rejected_share" not in p:
                    continue
                sh = float(p["rejected_share"])
                by_ratio = sh > max(ratio * base, floor)
                ex = excess_share(sh, base)
                print(f"  extra {p['views']}: share {100 * sh:.1f} %, excess {100 * ex:.1f} %; "
                      f"ratio {ratio:g} (floor {100 * floor:g} %): "
                      f"{'drop' if by_ratio else 'keep'}; excess {100 * exc:g} %: "
                      f"{'drop' if ex > exc else 'keep'}", flush=True)  # fmt: skip


def _parse_loop_set(text: str) -> dict:
    """``"key=value,..."`` -> ``FullModelSettings`` overrides (values read as JSON, else text;
    a dotted key sets a nested field: ``mesh.k=16``)."""
    out: dict = {}
    for item in filter(None, text.split(",")):
        key, _, val = item.partition("=")
        try:
            v = json.loads(val)
        except json.JSONDecodeError:
            v = val
        out[key.strip()] = v
    return out


def loop_of_saved(args) -> None:
    """``--points-of FILE...``: the outer loop and the mesh step again on the pair points of a
    row saved by ``--save`` (the capture simulated again from the file's name,
    ``SHAPE_NOISE_POINTS.pt``, with ``--views``, ``--size`` and ``--resolution``), once per
    ``--loop-set`` (FullModelSettings overrides; "" the defaults): the pairs stage is not
    repeated."""
    from torchrecon.eval import mesh_errors
    from torchrecon.fullmodel.pairs import PairPoints
    from torchrecon.fullmodel.pipeline import FullModelSettings, reconstruct_full

    for fn in args.points_of:
        d, grid, _, truth_saved = load_saved_row(fn)
        name, noise, _ = Path(fn).stem.rsplit("_", 2)
        ior = d.get("pair_ior") or ([args.ior] if args.ior is not None else None)
        if ior is None:
            raise SystemExit(f"{fn}: expected the pairs' index in the file or --ior, found neither")
        keep = ~torch.isin(d["pair_index"], torch.tensor(args.drop_pairs or [], dtype=torch.int64))
        raw = d.get("pair_points_raw")  # saved before the gated smoothing, where it acted
        if raw is not None:
            print(f"{fn}: the pair points before the gated smoothing", flush=True)
        pts = PairPoints(
            (d["pair_points"] if raw is None else raw)[keep].double(), d["pair_normals"][keep].double(),
            d["pair_index"][keep], [tuple(p) for p in d.get("pair_views") or []],
            [float(x) for x in ior],
        )  # fmt: skip
        if args.drop_pairs:
            print(f"{fn}: the points of pairs {args.drop_pairs} left out ({int((~keep).sum())} "
                  f"of {keep.numel()})", flush=True)  # fmt: skip
        c0 = time.process_time()
        views, truth, _, _, _ = load_shape(name, args.views, args.size, float(noise), args.source)
        print(f"{fn}: {pts.points.shape[0]} pair points, index {pts.median_ior:.4f}; capture "
              f"simulated again in {time.process_time() - c0:.0f} s CPU", flush=True)  # fmt: skip
        if len(truth.vertices) != len(truth_saved.vertices):
            raise SystemExit(f"{fn}: expected the saved row's truth, found another mesh")

        def err(mesh, truth=truth):
            return mesh_errors(mesh, truth, n_samples=args.samples).as_dict()

        for text in args.loop_set:
            dd = base_settings(args)
            if _flag(args, "rounds"):
                dd["outer_iters"] = args.rounds
            for key, v in _parse_loop_set(text).items():
                *head, last = key.split(".")
                node = dd
                for h in head:
                    node = node[h]
                node[last] = v
            settings = FullModelSettings.from_dict(dd, "bench")
            c0, t0 = time.process_time(), time.perf_counter()
            res = reconstruct_full(views, settings, error_fn=err, points=pts)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            if res.hull.grid.shape != grid.shape:
                raise SystemExit(f"{fn}: expected the saved grid {grid.shape}, found "
                                 f"{res.hull.grid.shape}")  # fmt: skip
            per = ", ".join(
                f"{st['stage']} {st['errors']['chamfer_mm']:.3f}" for st in res.stages
                if st.get("errors")
            )  # fmt: skip
            hull_mm = res.stages[0]["errors"]["chamfer_mm"]
            final_mm = res.stages[-1]["errors"]["chamfer_mm"]
            print(f"  [{text or 'defaults'}] Chamfer (mm) after: {per}; final / hull "
                  f"{100 * final_mm / hull_mm:.1f} %; {cpu:.0f} s CPU, {wall:.0f} s wall, load "
                  f"{Path('/proc/loadavg').read_text().split()[0]}", flush=True)  # fmt: skip
            for st in res.stages:
                if st["stage"] == "denoise":
                    print(f"    denoise: the pair points' noise {st['noise_mm']:.4f} mm "
                          f"({st['noise_voxels']:.3f} voxel; per pair "
                          f"{ {k: round(v, 4) for k, v in st['noise_mm_per_pair'].items()} }), "
                          f"gate {st['gate_voxels']} voxel: "
                          f"{'applied' if st['applied'] else 'not applied'}, median move "
                          f"{st['moved_median_mm']:.4f} mm, {st.get('hull_clipped', 0)} "
                          f"clipped to the hull", flush=True)  # fmt: skip
                if st["stage"] == "unseen":
                    print(f"    unseen: {st['held']} of {st['vertices']} vertices held toward "
                          f"the hull, {st['held_fully']} fully", flush=True)  # fmt: skip
                    if "hold_strength" in st:
                        print(f"    the hold's strength {st['hold_strength']:g} (silhouette "
                              f"pixels missed per strength {st['hold_mismatch_px']})", flush=True)  # fmt: skip
            if args.regions:
                axis = views_axis(views)
                print_regions(region_split(
                    res.mesh, res.hull_mesh, truth, pts.points, axis,
                    float(res.hull.grid.voxel_size), args.samples,
                ))  # fmt: skip


def _parse_variant(text: str) -> tuple[dict, str]:
    """``"key=value,..."`` -> (PNCConfig overrides, start)."""
    out, start = {}, "normals"
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, val = item.partition("=")
        if key == "start":
            start = val
            continue
        v: object = val
        for conv in (int, float):
            try:
                v = conv(val)
                break
            except ValueError:
                pass
        if key in ("estimate_ior", "pyramid", "pack"):
            v = bool(int(val))
        elif key in ("strides", "iters", "refine_levels"):
            v = tuple(int(x) for x in val.split(":") if x)
        out[key] = v
    return out, start


def _depth_report(tag, D, truth, two, rim, names, valid=None) -> None:
    """One line: per view the median signed error (mm) of the depth maps ``D (2, H, W)``
    against ``truth`` over all pixels, the rim (within 3 px of the edge) and the inside."""
    import numpy as np

    cells = []
    for k in range(2):
        m = ~np.isnan(truth[k]) & two[k]
        if valid is not None:
            m &= valid[k]
        e = 1e3 * (D[k].detach().cpu().double().numpy() - truth[k])
        parts = (("all", m), ("rim", m & (rim[k] <= 3)), ("in", m & (rim[k] > 3)))
        for part, sel in parts:
            med = float(np.median(e[sel])) if sel.any() else float("nan")
            cells.append(f"{part} {med:+.2f}")
        cells[-3] = f"view {names[k]}: " + cells[-3]
    print(f"  {tag:<44} " + ", ".join(cells) + " (mm)", flush=True)


def pair_depths(args) -> None:
    """``--pair-depths``: one pair's depth maps against the true first-hit depths (see above)."""
    from dataclasses import replace

    import numpy as np
    from scipy.ndimage import distance_transform_edt

    from torchrecon.fullmodel.hull import visual_hull
    from torchrecon.fullmodel.pairs import (
        PairSettings,
        hull_start_depths,
        normals_start_depths,
        select_pairs,
    )
    from torchrecon.fullmodel.pipeline import auto_grid
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path
    from torchrecon.surface import reconstruct_pairs

    for name in args.shapes or ["dish"]:
        for noise in args.noise:
            sim = simulate_turntable(
                str(turntable_scene_path(name)), n_views=args.views, size=args.size,
                noise_px=noise, seed=0,
            )  # fmt: skip
            views = sim.views
            corr = views.correspondences
            hull = visual_hull(
                views.silhouettes, views.K.double(), views.T_world_cam.double(),
                auto_grid(views, args.resolution),
            )  # fmt: skip
            pairs = select_pairs([float(c.turntable_angle) for c in corr], args.pairs)
            a, b = pairs[args.pair]
            pv = [corr[a], corr[b]]
            o_all, d_all = views.cameras.pixel_rays()
            truth, rim, two = [], [], []
            for v, c in zip((a, b), pv, strict=True):
                m = c.object_mask
                o, d = o_all[v, :, :, 0][m].numpy(), d_all[v, :, :, 0][m].numpy()
                loc, ray, _ = sim.mesh.ray.intersects_location(o, d, multiple_hits=False)
                T = views.T_world_cam[v].double().numpy()
                z = np.full(len(o), np.nan)
                z[ray] = (loc - T[:3, 3]) @ T[:3, 2]
                D = np.full(m.shape, np.nan)
                D[np.nonzero(m.numpy())] = z
                truth.append(D)
                rim.append(distance_transform_edt(m.numpy()))
                two.append(sim.n_interfaces[v].numpy() == 2)

            def report(tag, D, valid=None, ctx=(truth, two, rim, (a, b))):
                _depth_report(tag, D, *ctx, valid)

            print(
                f"{name}, noise {noise:.1f} px, pair {(a, b)}, {args.size} px, {args.views} views"
            )
            hd, _ = hull_start_depths(hull, pv)
            base = PairSettings().pnc
            nd = normals_start_depths(hd, pv, float(base.ior_init), PairSettings().start_rounds)
            filled = []
            for D in truth:
                _, (iy, ix) = distance_transform_edt(np.isnan(D), return_indices=True)
                filled.append(torch.as_tensor(D[iy, ix]))
            td = torch.stack(filled).to(hd)
            report("start: the hull's depth maps", hd)
            report("start: integrated from the normals", nd)
            for text in args.variant:
                over, start = _parse_variant(text)
                cfg = replace(base, **over)
                init = {"normals": nd, "hull": hd, "truth": td}[start]
                c0 = time.process_time()
                (res,) = reconstruct_pairs([pv], cfg, init_depths=[init])
                cpu = time.process_time() - c0
                report(f"[{text or 'the pairs default'}] index {res.ior:.3f}, {cpu:.0f} s CPU",
                       res.depth, res.valid.numpy())  # fmt: skip


def unseen_overrides(
    held: float | None, max_move: float | None, move_depth: float | None
) -> dict[str, float | None]:
    """FullModelSettings overrides of ``--unseen-hull``, ``--unseen-max-move`` and
    ``--unseen-move-depth`` (each's first value): None leaves the pipeline's default, 0 turns
    the rule off (``unseen_hull`` None: no hold; ``unseen_hull_max_move`` None: every unseen
    vertex held; ``unseen_hull_move_depth`` None: the move rule everywhere), a positive value
    sets it (voxels). A negative value is one line (SystemExit)."""
    out: dict[str, float | None] = {}
    for flag, key, v in (
        ("--unseen-hull", "unseen_hull", held),
        ("--unseen-max-move", "unseen_hull_max_move", max_move),
        ("--unseen-move-depth", "unseen_hull_move_depth", move_depth),
    ):
        if v is None:
            continue
        if not v >= 0:
            raise SystemExit(f"{flag}: expected 0 (off) or a number of voxels > 0, found {v}")
        out[key] = float(v) if v > 0 else None
    return out


def base_settings(args) -> dict:
    """The FullModelSettings mapping the rows start from: the pipeline's defaults at
    ``--resolution``, with the ``--config`` file merged in where one is given."""
    from torchrecon.config import deep_merge, load_yaml_mapping
    from torchrecon.fullmodel.pipeline import FullModelSettings

    d = FullModelSettings(resolution=args.resolution).to_dict()
    if getattr(args, "config", None):
        if not Path(args.config).is_file():
            raise SystemExit(f"--config: expected a settings file, found no file {args.config}")
        d = deep_merge(d, load_yaml_mapping(args.config, "full-model settings"))
        d["resolution"] = args.resolution
        FullModelSettings.from_dict(d, args.config)  # checked here: one line on a bad field
    return d


# the flags a --config file's values give way to only where they are given: None when not given
BENCH_DEFAULTS = {"stride": 1, "extra_pairs": 0, "rounds": 2, "mesh": "implicit"}


def given_and_defaults(args) -> None:
    """``args.given``: the flags of :data:`BENCH_DEFAULTS` and ``--pairs`` that were given
    (parsed with default None, so a flag given at its default value counts), then the
    benchmark's defaults filled in for the others (``--pairs`` is resolved per mode)."""
    args.given = {k for k in ("pairs", *BENCH_DEFAULTS) if getattr(args, k) is not None}
    for k, v in BENCH_DEFAULTS.items():
        if getattr(args, k) is None:
            setattr(args, k, v)


def _flag(args, name: str) -> bool:
    """Whether the flag ``name`` sets its value: always without ``--config``, with one only
    where it was given."""
    return not getattr(args, "config", None) or name in getattr(args, "given", set())


def run_one(name, noise, points_mode, args):
    from torchrecon.eval import mesh_errors
    from torchrecon.fullmodel.pipeline import FullModelSettings, reconstruct_full

    t0 = time.perf_counter()
    views, truth, concave, source, two = load_shape(name, args.views, args.size, noise, args.source)
    t_sim = time.perf_counter() - t0
    d = base_settings(args)
    for flag, key in (("pairs", "n_pairs"), ("stride", "stride"), ("extra_pairs", "extra_pairs")):
        if _flag(args, flag):
            d["pairs"][key] = getattr(args, flag)
    if args.ior_agree is not None:  # one index for the estimated pairs where they disagree
        d["pairs"]["ior_agree"] = args.ior_agree if args.ior_agree > 0 else None
    if args.extra_max_rejected is not None:  # drop the extra pairs whose filters reject that much
        d["pairs"]["extra_max_rejected"] = args.extra_max_rejected
    if args.extra_rejected_ratio is not None:  # ... that many times the estimated pairs' share
        d["pairs"]["extra_rejected_ratio"] = args.extra_rejected_ratio
    if args.extra_rejected_floor is not None:  # ... and above this share
        d["pairs"]["extra_rejected_floor"] = args.extra_rejected_floor
    if args.extra_rejected_excess is not None:  # ... beyond the estimated pairs' share by this
        d["pairs"]["extra_rejected_excess"] = args.extra_rejected_excess
    if args.line_recentre is not None:  # the consolidation's clusters looked up again
        d["consolidate"]["line_recentre"] = args.line_recentre
    if args.line_radius_min is not None:  # the consolidation's line cylinder widened
        d["consolidate"]["line_radius_min"] = args.line_radius_min
    if args.n_data is not None:  # ... and the points per cluster
        d["consolidate"]["n_data"] = args.n_data
    if args.init is not None:
        d["pairs"]["init"] = args.init
    if args.pnc == "full":  # the surface stage's own default schedule (three levels)
        from torchrecon.surface import PNCConfig

        d["pairs"]["pnc"] = PNCConfig().to_dict()
    elif args.pnc == "short":  # the pairs' earlier short schedule
        from torchrecon.fullmodel.pairs import short_pnc

        d["pairs"]["pnc"] = short_pnc().to_dict()
    if args.surface_config is not None:  # a surface preset laid over the pairs' schedule
        import yaml

        from torchrecon.fullmodel.pairs import preset_pnc
        from torchrecon.surface import PNCConfig

        with open(args.surface_config) as f:
            preset = yaml.safe_load(f) or {}
        base = PNCConfig.from_dict(d["pairs"]["pnc"], "bench")
        d["pairs"]["pnc"] = preset_pnc(preset, base, args.surface_config).to_dict()
    if args.denoise is not None:
        d["pairs"]["pnc"]["denoise_window"] = args.denoise
    if args.robust_scale is not None:
        d["pairs"]["pnc"]["robust_scale"] = args.robust_scale
    if args.ior is not None:  # a known index, kept fixed by the surface stage
        d["pairs"]["ior"] = args.ior
    if args.path_check:  # drop the pixels whose rays enter the hull twice
        d["pairs"]["path_check"] = True
    if args.stuck_ior is not None:  # re-solve a pair whose index never left its start
        d["pairs"]["stuck_ior"] = args.stuck_ior
    if args.hull_offset is not None:  # the pairs' inward move of views outside the hull
        d["pairs"]["hull_offset"] = args.hull_offset if args.hull_offset >= 0 else None
    if args.hull_offset_extra is not None:  # the extra pairs' trigger of that move
        d["pairs"]["hull_offset_extra"] = args.hull_offset_extra
    if args.max_residual is not None:  # the pairs' PNC residual filter (0: off)
        d["pairs"]["max_residual"] = args.max_residual if args.max_residual > 0 else None
    if _flag(args, "rounds"):
        d["outer_iters"] = args.rounds
    if _flag(args, "mesh"):
        d["mesh"]["method"] = args.mesh
    d.update(unseen_overrides(args.unseen_hull[0], args.unseen_max_move[0], args.unseen_move_depth))
    if args.unseen_at is not None:  # after each consolidation step or once before the mesh
        d["unseen_hull_at"] = args.unseen_at
    if args.unseen_check:  # the hold's strength chosen by the silhouettes
        d["unseen_hull_check"] = True
    settings = FullModelSettings.from_dict(d, "bench")

    def err(mesh):
        return mesh_errors(mesh, truth, n_samples=args.samples).as_dict()

    pts = None
    if points_mode == "ideal":
        pts = ideal_points(name, views, args.pairs, args.size)
    t1, c1 = time.perf_counter(), time.process_time()
    res = reconstruct_full(views, settings, error_fn=err, points=pts)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c1
    stages = {s["stage"]: s for s in res.stages}
    pts_err = None
    if res.pairs is not None and res.pairs.points.shape[0]:
        from scipy.spatial import cKDTree

        g = torch.Generator().manual_seed(0)
        p = res.pairs.points
        p = p[torch.randperm(p.shape[0], generator=g)[:3000]].detach().cpu().double().numpy()
        q, fi = truth.sample(200000, return_index=True, seed=0)
        _, nn = cKDTree(q).query(p)
        # signed along the truth's normal at the nearest surface sample (mm, + outside)
        sd = 1e3 * ((p - q[nn]) * truth.face_normals[fi[nn]]).sum(-1)
        pts_err = {
            "median_abs_mm": float(torch.tensor(abs(sd)).median()),
            "median_signed_mm": float(torch.tensor(sd).median()),
        }
    axis = views_axis(views)
    if args.save:
        save_model(res, truth, Path(args.save) / f"{name}_{noise:.1f}_{points_mode}.pt", axis)
    regions = None
    if args.regions:
        regions = region_split(
            res.mesh, res.hull_mesh, truth, None if res.pairs is None else res.pairs.points,
            axis, float(res.hull.grid.voxel_size), args.samples,
        )  # fmt: skip
    hull = stages["hull"]["errors"]
    final = stages["mesh"]["errors"]
    ratio = final["chamfer_mm"] / hull["chamfer_mm"]
    if concave:
        target = 0.5 if noise == 0 else 0.7
    else:
        target = 1.0
    return {
        "shape": name,
        "source": source,
        "concave": concave,
        "noise_px": noise,
        "points": points_mode,
        "two_refraction_share": two,
        "hull_chamfer_mm": hull["chamfer_mm"],
        "final_chamfer_mm": final["chamfer_mm"],
        "ratio": ratio,
        "target_ratio": target,
        "met": ratio <= target,
        "hull_hausdorff_mm": hull["hausdorff_mm"],
        "final_hausdorff_mm": final["hausdorff_mm"],
        "final_normal_consistency": final["normal_consistency"],
        "final_within_0.5mm": final["within_tol"],
        "stages": [
            {k: v for k, v in s.items() if k in ("stage", "seconds", "cpu_seconds")}
            | {"chamfer_mm": (s.get("errors") or {}).get("chamfer_mm")}
            for s in res.stages
        ],
        "history": res.history,
        "pairs": None if res.pairs is None else res.pairs.stats,
        "pair_points_to_truth": pts_err,
        "denoise": stages.get("denoise"),  # the pair points' measured noise and the gate
        "regions": regions,
        "simulate_s": t_sim,
        "pipeline_s": wall,
        "pipeline_cpu_s": cpu,
        "peak_gb": peak_gb(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small and fast")
    ap.add_argument("--shapes", nargs="+", default=None)
    ap.add_argument(
        "--source",
        choices=("lab", "implicit"),
        default=None,
        help="the virtual lab's turntable scenes (default when installed) or the implicit shapes",
    )
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.5])
    ap.add_argument("--points", nargs="+", default=["pnc"], choices=("pnc", "ideal"))
    ap.add_argument("--views", type=int, default=None)
    ap.add_argument("--size", type=int, default=None)
    ap.add_argument("--resolution", type=int, default=None)
    ap.add_argument("--pairs", type=int, default=None)
    ap.add_argument("--stride", type=int, default=None, help="pairs.stride (default 1)")
    ap.add_argument(
        "--hull-offset", type=float, default=None,
        help="the pairs' hull_offset in voxels (a negative value: off)",
    )  # fmt: skip
    ap.add_argument(
        "--hull-offset-extra", type=float, default=None,
        help="the extra pairs' trigger of the hull offset in voxels (pairs.hull_offset_extra)",
    )  # fmt: skip
    ap.add_argument("--rounds", type=int, default=None, help="outer rounds (default 2)")
    ap.add_argument("--mesh", default=None, choices=("poisson", "implicit"),
                    help="the mesh method (default implicit)")  # fmt: skip
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--pnc", default="default", choices=("default", "short", "full"),
        help="the surface stage's schedule per pair: the pipeline's default (pairs.pair_pnc), "
        "the earlier short one (pairs.short_pnc) or PNCConfig()",
    )  # fmt: skip
    ap.add_argument(
        "--denoise", type=int, default=None,
        help="the surface stage's denoise_window (0: off, for exact correspondences)",
    )  # fmt: skip
    ap.add_argument(
        "--robust-scale", type=float, default=None,
        help="the surface stage's robust_scale for the pairs (the robust PNC term; 0: off)",
    )  # fmt: skip
    ap.add_argument(
        "--surface-config", default=None,
        help="a surface-stage preset (e.g. configs/surface/converged.yaml) laid over the pairs' "
        "schedule (pairs.preset_pnc: a preset for the stage's three levels fitted to the "
        "pairs' two)",
    )  # fmt: skip
    ap.add_argument(
        "--init", default=None, choices=("normals", "hull", "pnc"),
        help="the pairs' start (pairs.init): the hull's depth maps integrated from the "
        "refraction normals (the default), the hull's depth maps, or the surface stage's own init",
    )  # fmt: skip
    ap.add_argument(
        "--ior", type=float, default=None,
        help="a known refractive index for the pairs (pairs.ior; default: estimated per pair)",
    )  # fmt: skip
    ap.add_argument(
        "--path-check", action="store_true",
        help="drop the pixels whose camera or incident ray enters the hull twice (pairs.path_check)",
    )  # fmt: skip
    ap.add_argument(
        "--max-residual", type=float, default=None,
        help="the pairs' PNC residual filter (pairs.max_residual; 0: keep all)",
    )  # fmt: skip
    ap.add_argument(
        "--stuck-ior", type=float, default=None,
        help="re-solve a pair whose index stays within this of its start at the other pairs' "
        "median index (pairs.stuck_ior; 0: off)",
    )  # fmt: skip
    ap.add_argument(
        "--ior-agree", type=float, default=None,
        help="where the estimated pairs' indices spread more than this, all are solved again at "
        "the index of lowest summed energy (pairs.ior_agree; 0: off)",
    )  # fmt: skip
    ap.add_argument(
        "--extra-pairs", type=int, default=None,
        help="pairs solved after --pairs with the index fixed at their median (pairs.extra_pairs; "
        "default 0)",
    )  # fmt: skip
    ap.add_argument(
        "--extra-max-rejected", type=float, default=None,
        help="drop an extra pair whose share of solved points rejected by the residual filter and "
        "the hull margin is above this (pairs.extra_max_rejected)",
    )  # fmt: skip
    ap.add_argument(
        "--extra-rejected-ratio", type=float, default=None,
        help="drop an extra pair whose rejected share is above this many times the estimated "
        "pairs' pooled share (pairs.extra_rejected_ratio)",
    )  # fmt: skip
    ap.add_argument(
        "--extra-rejected-floor", type=float, default=None,
        help="the ratio test drops an extra pair only above this share too "
        "(pairs.extra_rejected_floor, 0.1)",
    )  # fmt: skip
    ap.add_argument(
        "--extra-rejected-excess", type=float, default=None,
        help="drop an extra pair whose rejected share s is above the estimated pairs' pooled "
        "share b by this share of 1 - b (pairs.extra_rejected_excess)",
    )  # fmt: skip
    ap.add_argument(
        "--line-recentre", type=int, default=None,
        help="the consolidation's clusters looked up again this many times around their "
        "median depth (consolidate.line_recentre)",
    )  # fmt: skip
    ap.add_argument(
        "--line-radius-min", type=float, default=None,
        help="the consolidation's line cylinder at least this many sample spacings "
        "(consolidate.line_radius_min, 2)",
    )  # fmt: skip
    ap.add_argument(
        "--n-data", type=int, default=None,
        help="data points per consolidation cluster at most (consolidate.n_data, 16)",
    )  # fmt: skip
    ap.add_argument(
        "--decisions-of", nargs="+", default=None,
        help="JSON files written by --out: each extra pair's rejected share against the "
        "estimated pairs' pooled one and what each test decides (--extra-rejected-ratio, "
        "--extra-rejected-floor, --extra-rejected-excess)",
    )  # fmt: skip
    ap.add_argument(
        "--regions", action="store_true",
        help="split the final mesh's and the hull's Chamfer over the true surface: seen by the "
        "pairs (within a voxel of a kept point) or not, side or cap (normal within 45 degrees "
        "of the turntable axis)",
    )  # fmt: skip
    ap.add_argument("--regions-of", nargs="+", default=None,
                    help="files written by --save: their region split (see --regions)")  # fmt: skip
    ap.add_argument("--out", default=None)
    ap.add_argument("--plot", default=None)
    ap.add_argument("--save", default=None, help="a folder: keep each row's model (see above)")
    ap.add_argument("--remesh", nargs="+", default=None, help="files written by --save")
    ap.add_argument("--mesh-methods", nargs="+", default=["implicit"],
                    choices=("poisson", "implicit"))  # fmt: skip
    ap.add_argument("--mesh-k", type=int, nargs="+", default=[8])
    ap.add_argument("--unseen-hull", type=float, nargs="+", default=[None],
                    help="the loop's model held toward the hull beyond this many voxels from "
                    "every pair point before the mesh step (unseen_hull; with --remesh one run "
                    "per value; else the first value; 0: off, not held; not given: the "
                    "pipeline's default)")  # fmt: skip
    ap.add_argument("--unseen-max-move", type=float, nargs="+", default=[None],
                    help="with --unseen-hull: a vertex the loop moved more than this many voxels "
                    "is not held (unseen_hull_max_move; with --remesh one run per value; else the "
                    "first value; 0: off, every unseen vertex held; not given: the pipeline's "
                    "default)")  # fmt: skip
    ap.add_argument("--unseen-move-depth", type=float, default=None,
                    help="with --unseen-max-move: the move rule only where the 16 nearest pair "
                    "points lie a median of this many voxels inside the hull "
                    "(unseen_hull_move_depth; 0: off, the move rule everywhere; not given: the "
                    "pipeline's default)")  # fmt: skip
    ap.add_argument("--unseen-at", default=None, choices=("mesh", "consolidation"),
                    help="where the hold acts (unseen_hull_at; not given: the pipeline's "
                    "default)")  # fmt: skip
    ap.add_argument("--unseen-check", action="store_true",
                    help="the hold's strength chosen by the silhouettes (unseen_hull_check)")  # fmt: skip
    ap.add_argument("--poisson-depth", type=int, nargs="+", default=[8])
    ap.add_argument("--trim-margin", type=float, nargs="+", default=[1.0])
    ap.add_argument("--mesh-normals", nargs="+", default=["pca"], choices=("pca", "given"),
                    help="with --remesh: the mesh step's normals (mesh.normals)")  # fmt: skip
    ap.add_argument("--normal-k", type=int, nargs="+", default=[24],
                    help="with --remesh: the tangent planes' neighbours (mesh.normal_k)")  # fmt: skip
    ap.add_argument("--points-of", nargs="+", default=None,
                    help="files written by --save: the loop and the mesh again on their pair "
                    "points, once per --loop-set")  # fmt: skip
    ap.add_argument("--pairs-of", nargs="+", default=None,
                    help="files written by --save: each pair's kept points against the truth "
                    "(pair k: the k-th pair tried, refused ones counted)")  # fmt: skip
    ap.add_argument("--drop-pairs", nargs="+", type=int, default=None,
                    help="with --points-of: leave out the saved points of these pairs (0, 1, ...: "
                    "the estimated pairs, then the extra ones)")  # fmt: skip
    ap.add_argument("--loop-set", nargs="+", default=[""],
                    help='with --points-of: FullModelSettings overrides, "key=value,..." each')  # fmt: skip
    ap.add_argument("--config", default=None,
                    help="a FullModelSettings file (YAML/JSON, e.g. configs/fullmodel/combined.yaml) "
                    "laid over the pipeline's defaults in place of the benchmark's own: "
                    "--pairs, --stride, --extra-pairs, --rounds and --mesh then act only where "
                    "given; every other flag given lays its setting on top")  # fmt: skip
    ap.add_argument("--pair-depths", action="store_true", help="one pair vs the true depths")
    ap.add_argument("--pair", type=int, default=0, help="with --pair-depths: which pair")
    ap.add_argument("--variant", nargs="+", default=[""], help="with --pair-depths (see above)")
    args = ap.parse_args()
    given_and_defaults(args)
    if args.pair_depths:
        torch.set_num_threads(args.threads)
        args.views, args.size = args.views or 72, args.size or 128
        args.resolution = args.resolution or 96
        args.pairs = args.pairs if args.pairs is not None else 2
        pair_depths(args)
        return
    if args.remesh:
        torch.set_num_threads(args.threads)
        remesh(args)
        return
    if args.regions_of:
        torch.set_num_threads(args.threads)
        regions_of_saved(args)
        return
    if args.pairs_of:
        pairs_of_saved(args)
        return
    if args.decisions_of:
        decisions_of(args)
        return
    if args.points_of:
        torch.set_num_threads(args.threads)
        args.views, args.size = args.views or 72, args.size or 256
        args.resolution = args.resolution or 128
        args.source = args.source or "lab"
        loop_of_saved(args)
        return
    q = args.quick
    args.views = args.views or (24 if q else 72)
    args.size = args.size or (48 if q else 256)
    args.resolution = args.resolution or (48 if q else 128)
    args.pairs = args.pairs if args.pairs is not None else (1 if q else 4)
    args.source = args.source or ("lab" if lab_available() else "implicit")
    if args.source == "lab":
        default = (
            ["dish", "convex"] if q else ["dish", "saddle", "ring", "figurine", "convex", "bowl"]
        )
    else:
        default = ["bowl", "sphere"] if q else ["bowl", "dent", "sphere"]
    shapes = args.shapes or default
    torch.set_num_threads(args.threads)

    from torchrecon.errors import TorchreconError

    rows, failed = [], []
    for name in shapes:
        for noise in args.noise:
            for pm in args.points:
                try:
                    r = run_one(name, noise, pm, args)
                except TorchreconError as e:  # e.g. the surface stage gave no usable point
                    print(f"{name:<7} noise {noise:.1f} px, {pm:<5}: FAILED: {e}", flush=True)
                    failed.append({"shape": name, "noise_px": noise, "points": pm, "error": str(e)})
                    continue
                if r is None:
                    continue
                rows.append(r)
                print(
                    f"{name:<7} noise {noise:.1f} px, {pm:<5}: hull {r['hull_chamfer_mm']:.2f} mm -> "
                    f"final {r['final_chamfer_mm']:.2f} mm ({100 * r['ratio']:.0f} %, target "
                    f"<= {100 * r['target_ratio']:.0f} %: {'met' if r['met'] else 'MISSED'}), "
                    f"{r['pipeline_s']:.0f} s ({r['pipeline_cpu_s']:.0f} s CPU), peak {r['peak_gb']:.2f} GB",
                    flush=True,
                )
                per = ", ".join(
                    f"{st['stage']} {st['chamfer_mm']:.2f}"
                    for st in r["stages"]
                    if st["chamfer_mm"] is not None
                )
                extra = ""
                if r["two_refraction_share"] is not None:
                    extra += f"; rays with two interfaces {100 * r['two_refraction_share']:.0f} %"
                for ps in r["pairs"] or []:
                    if "skipped" in ps:
                        extra += f"; pair {ps['views']} skipped: {ps['skipped'][:90]}"
                    if "points" in ps:
                        extra += (
                            f"; pair {ps['views']}: {ps['points']} points kept, "
                            f"{ps['dropped_residual']} dropped by the residual, "
                            f"{ps['dropped_outside_hull']} outside the hull, "
                            f"{ps.get('dropped_path', 0)} by the path check, strides "
                            f"{ps.get('strides', '?')}"
                        )
                        if "rejected_share" in ps:
                            extra += f", rejected {100 * ps['rejected_share']:.1f} %"
                            if "points_dropped" in ps:
                                extra += f" ({ps['points_dropped']} kept points dropped with it)"
                        if "hull_median_sd" in ps:
                            med = "/".join(f"{1e3 * x:+.2f}" for x in ps["hull_median_sd"])
                            off = "/".join(f"{1e3 * x:.2f}" for x in ps["hull_offset"])
                            extra += f", to the hull {med} mm per view, moved in {off} mm"
                pe = r["pair_points_to_truth"]
                if pe is not None:
                    extra += (
                        f"; pair points to the truth: median |d| {pe['median_abs_mm']:.2f} mm, "
                        f"signed {pe['median_signed_mm']:+.2f} mm (+ outside)"
                    )
                for ps in r["pairs"] or []:
                    if "ior" in ps:
                        fixed = ", extra, fixed" if ps.get("extra") else ""
                        extra += f"; IOR {ps['ior']:.3f} ({ps.get('start', '?')} start{fixed})"
                        if "ior_agree" in ps:
                            ag = ps["ior_agree"]
                            es = ", ".join(
                                f"{c:.3f}: {e:.4g}"
                                for c, e in zip(ag["candidates"], ag["energies"], strict=True)
                            )
                            extra += (
                                f" (estimated {ps['ior_estimated']:.3f}; summed energies "
                                f"{es}; {ag['cpu_seconds']:.0f} s CPU)"
                            )
                    if "cpu_seconds" in ps:
                        extra += f", {ps['cpu_seconds']:.0f} s CPU"
                print(f"    Chamfer (mm) after: {per}{extra}", flush=True)
                if r["regions"] is not None:
                    print_regions(r["regions"])
    print()
    print(f"{'figure':<52} {'value':>10} {'target':>10}")
    for r in rows:
        tag = f"{r['shape']} {r['noise_px']:.1f}px {r['points']}"
        print(
            f"{'final / hull Chamfer, ' + tag:<52} {100 * r['ratio']:>9.0f}% {'<= ' + str(int(100 * r['target_ratio'])) + '%':>10}"
        )
        print(
            f"{'end-to-end time (s), ' + tag:<52} {r['simulate_s'] + r['pipeline_s']:>10.0f} {'<= 600':>10}"
        )
    if rows:
        print(f"{'peak memory (GB)':<52} {max(r['peak_gb'] for r in rows):>10.2f} {'<= 8':>10}")
    doc = {
        "settings": {k: v for k, v in vars(args).items()},
        "threads": torch.get_num_threads(),
        "rows": rows,
        "failed": failed,
    }
    if args.out:
        Path(args.out).write_text(json.dumps(doc, indent=1, default=str))
    if args.plot and rows:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("(matplotlib not installed: no plot)")
            return
        fig, ax = plt.subplots(figsize=(1.6 * len(rows) + 2, 3.2))
        xs = range(len(rows))
        ax.bar([x - 0.2 for x in xs], [r["hull_chamfer_mm"] for r in rows], 0.4, label="hull")
        ax.bar([x + 0.2 for x in xs], [r["final_chamfer_mm"] for r in rows], 0.4, label="final")
        ax.set_xticks(list(xs))
        ax.set_xticklabels(
            [f"{r['shape']}\n{r['noise_px']:.1f}px {r['points']}" for r in rows], fontsize=8
        )
        ax.set_ylabel("Chamfer (mm)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
    _ = math


if __name__ == "__main__":
    main()
