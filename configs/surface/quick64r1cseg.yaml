# PNCConfig preset "quick64r1cseg" (torchrecon surface --config configs/surface/quick64r1cseg.yaml):
# configs/surface/quick64r1c.yaml (quick64r1 with the 128 px round's solves capped at 50 steps)
# with the segment-weighted PNC residual of configs/surface/quick64r1seg.yaml (segment_weight
# 0.4). Measured at 256 px, one thread (docs/surface.md, "The segment-weighted residual"): the
# exact sphere and ellipsoid and the noisy sphere (0.106 % / 0.47 deg / -0.0014), ellipsoid and
# blob meet every target on the benchmark's noise draw (on another, --seed 1, only the blob);
# the exact thin lens's index (-0.0042) and the exact blob's depth (0.163 %) do not: opt-in,
# not the default.
refine_method: converged
refine_levels: [0, 1]
refine_rounds: 1
refine_rounds_later: 1
refine_ior_later: 0.0025
iters: [100, 0, 0]
converged_polish: 40
polish_iters: [0, 0, 20]
packed_lbfgs: true
packed_lbfgs_cast_tol: 1.0e-5
converged_pack_points: true
segment_weight: 0.4
converged_steps_later: 50
