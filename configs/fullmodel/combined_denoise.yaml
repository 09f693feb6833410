# FullModelSettings preset "combined + gated smoothing" (torchrecon fullmodel INPUT --config
# configs/fullmodel/combined_denoise.yaml; python tools/bench_fullmodel.py --config ...): the
# combined setting (combined.yaml, the same fields) and the pair points smoothed along their
# normals where their measured noise is at least denoise.noise_min voxels (fullmodel/denoise.py;
# docs/fullmodel.md, "Noisy pair points smoothed, gated on their measured noise"): measured on
# the 256 px noisy ring (76.9 -> 68.7 % of the hull's error) and figurine (74.9 -> 74.2 %) only.
resolution: 128
outer_iters: 1
unseen_hull: 1.0
unseen_hull_max_move: 1.0
unseen_hull_move_depth: 2.5
pairs:
  n_pairs: 2
  extra_pairs: 4
  extra_rejected_ratio: 3.0
  extra_rejected_excess: 0.21
  ior_agree: 0.03
consolidate:
  outer_iters: 4      # the pipeline's own (a partial section keeps it since the settings fix; stated for the reader)
  line_recentre: 3
denoise:
  noise_min: 0.03     # voxels: noisy ring, figurine 0.054, 0.062; exact ring, figurine 0.012, 0.024
  radius: 2.0
  range_sigmas: 8.0
  iters: 3
