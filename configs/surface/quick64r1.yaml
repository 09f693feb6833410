# PNCConfig preset "quick64r1" (torchrecon surface --config configs/surface/quick64r1.yaml):
# configs/surface/quick64r.yaml with one converged round on the 64 x 64 grid instead of two
# (refine_rounds 1: the points c - h, c + h and their vertex around the coarse search's index,
# h = refine_ior 0.01; the 128 x 128 round after it unchanged). Counted on the exact 256 px
# sphere: the second 64 px round's 90 evaluations never moved the index kept (1.49673 after
# both), so the answer is quick64r's to every digit there. The rows and the batch of 8:
# docs/surface.md, "Fewer evaluations".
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
