# PNCConfig preset "quick64r1c" (torchrecon surface --config configs/surface/quick64r1c.yaml):
# configs/surface/quick64r1.yaml with the 128 x 128 round's converged solves capped at 50
# L-BFGS steps instead of 100 (converged_steps_later; its first solve from the upsampled 64 px
# depths ran to the 100-step limit), the coarse search unchanged. The rows (every exact and
# noisy row of the five shapes) and the counts: docs/surface.md, "A fused coarse search".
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
converged_steps_later: 50
