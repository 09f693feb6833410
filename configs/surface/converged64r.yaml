# PNCConfig preset "converged64r" (torchrecon surface --config configs/surface/converged64r.yaml):
# configs/surface/converged64.yaml (the converged IOR refinement on the stride-4 level, 64 x 64
# at 256 px) followed by one short converged round on the stride-2 level (128 x 128) around
# the index found (half-width refine_ior_later: three more profile points and their vertex,
# each solved by L-BFGS), then the finest grid polished at that index by at most
# converged_polish L-BFGS steps (no Adam on the finer levels). The 64 x 64 grid's own index
# bias (blob -0.0041, ellipsoid -0.0046) goes; the A/B rows: docs/surface.md, "Per-level
# polish counts and a short converged round on 128 x 128".
refine_method: converged
refine_levels: [0, 1]
refine_rounds: 2
refine_rounds_later: 1
refine_ior_later: 0.0025
iters: [100, 0, 0]
converged_polish: 40
