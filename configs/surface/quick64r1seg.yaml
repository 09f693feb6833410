# PNCConfig preset "quick64r1seg" (torchrecon surface --config configs/surface/quick64r1seg.yaml):
# configs/surface/quick64r1.yaml with the segment-weighted PNC residual (segment_weight 0.4: each
# residual 1 - |P . S| times (|F - B| / L)^2, L = 0.4 x the object's radius estimate). The plain
# residual's noise floor falls as 1 / |F - B|^2, so on noisy rays a thicker object scores lower
# whatever its fit (tools/surface_shift_profile.py); weighted, the floor does not depend on the
# thickness. Measured at 256 px, one thread (docs/surface.md, "The segment-weighted residual"):
# the noisy sphere, ellipsoid and blob and the exact ellipsoid meet every target on the
# benchmark's noise draw (none did with quick64r1; on another draw, --seed 1, only the blob);
# the exact thin lens's index moves -0.0004 -> -0.0042 and the exact blob's depth
# 0.057 -> 0.151 % (targets 0.003, 0.15 %): opt-in, not the default.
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
