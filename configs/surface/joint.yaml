# PNCConfig preset "joint" (torchrecon surface --config configs/surface/joint.yaml): the fine
# IOR refinement as a joint second-order step on (common depth offset, index) -- six energies
# on a stencil with the depths' shape held, the quadratic's minimum, the depths re-solved
# once there -- in place of the profile search's four re-fitted points, for two rounds:
# about half the full-resolution evaluations of the default refinement. Measured (it does
# not hold the default's accuracy): docs/surface.md, "A scale-adaptive robust term ... and a
# joint (offset, IOR) step".
refine_method: joint
refine_rounds: 2
