# PNCConfig preset "quick64r" (torchrecon surface --config configs/surface/quick64r.yaml):
# configs/surface/converged64r.yaml with the packed L-BFGS and its smooth energy
# (packed_lbfgs, packed_lbfgs_cast_tol 1e-5: the path whose exact rows meet every target on
# the sphere, ellipsoid, thin lens and blob), one pair's two profile points c - h and c + h
# of a round solved as one packed problem (converged_pack_points), and the finest grid's
# polish at the index found cut from 40 to 20 L-BFGS steps (polish_iters; the index is decided
# before it). The A/B rows and the profile: docs/surface.md, "Where one pair's time goes".
refine_method: converged
refine_levels: [0, 1]
refine_rounds: 2
refine_rounds_later: 1
refine_ior_later: 0.0025
iters: [100, 0, 0]
converged_polish: 40
polish_iters: [0, 0, 20]
packed_lbfgs: true
packed_lbfgs_cast_tol: 1.0e-5
converged_pack_points: true
