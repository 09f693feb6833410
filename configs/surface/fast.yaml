# PNCConfig preset "fast" (torchrecon surface --config configs/surface/fast.yaml):
# the fine IOR refinement on the stride-2 level (4x fewer pixels than the finest) with
# 2.5x the default's gentle step, the finest level's Adam as the full-resolution polish at
# the index found, and a fourth round of the coarse offset/IOR search (the rounds' index
# steps hit their bound in three). About 35 % less CPU than the defaults at 256 x 256;
# the A/B rows, what it gains and loses: docs/surface.md, "The schedule".
refine_levels: [-2]
refine_lr_scale: 0.5
search_rounds: 4
