# PNCConfig preset "converged" (torchrecon surface --config configs/surface/converged.yaml):
# the IOR refined on the stride-2 level by a parabola search on the converged profile (every
# profile point's depths solved at its own index by L-BFGS until the energy stops falling, the
# vertex fitted through the points solved; two rounds), then the finest grid polished at the
# index found by at most 40 L-BFGS steps of the depths (in place of the finest level's Adam,
# which knocks converged depths off: measured). Full-resolution evaluations: about 85 instead
# of about 270. The A/B rows, what it gains and loses: docs/surface.md, "Converged profile
# points".
refine_method: converged
refine_levels: [-2]
refine_rounds: 2
iters: [100, 60, 0]
converged_polish: 40
