# PNCConfig preset "converged64" (torchrecon surface --config configs/surface/converged64.yaml):
# the converged IOR refinement of configs/surface/converged.yaml run on the stride-4 level
# (64 x 64 at 256 px) right after its Adam, then the depths polished at the index found on
# the stride-2 and on the finest grid by at most converged_polish L-BFGS steps each (no Adam
# on either). The A/B rows: docs/surface.md, "The converged refinement on the coarsest level".
refine_method: converged
refine_levels: [0]
refine_rounds: 2
iters: [100, 0, 0]
converged_polish: 40
