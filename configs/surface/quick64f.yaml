# PNCConfig preset "quick64f" (torchrecon surface --config configs/surface/quick64f.yaml):
# configs/surface/quick64r1.yaml with the fused coarse search (search_fused): each of its three
# rounds solves the two offsets and the two indices from the round's best point as one packed
# problem, then the offset's vertex, the index's vertex and both together as one more -- 7
# packed Adam solves of 40 steps instead of 13 (280 evaluations instead of 520) -- and the
# 128 x 128 round's solves capped at 50 L-BFGS steps instead of 100 (converged_steps_later;
# its first solve from the upsampled 64 px depths ran to the 100-step limit). The rows, the
# counts and the batch of 8: docs/surface.md, "A fused coarse search".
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
search_fused: true
converged_steps_later: 50
