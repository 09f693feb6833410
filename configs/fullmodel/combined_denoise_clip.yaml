# FullModelSettings preset "combined + gated smoothing + hull clip" (torchrecon fullmodel INPUT
# --config configs/fullmodel/combined_denoise_clip.yaml; python tools/bench_fullmodel.py
# --config ...): combined_denoise.yaml (the same fields) and, where the noise gate opens, the
# pair points farther than half a voxel outside the visual hull moved back along their normals
# to half a voxel before the smoothing (denoise.hull_clip, fullmodel/denoise.py;
# docs/fullmodel.md, "Pair points outside the hull clipped back"). Below the gate (every exact
# row read: 0.012-0.024 voxel) it runs as combined.yaml.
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
  outer_iters: 4      # the pipeline's own (stated for the reader)
  line_recentre: 3
denoise:
  noise_min: 0.03     # voxels: noisy ring, figurine 0.054, 0.062; exact ring, figurine 0.012, 0.024
  radius: 2.0
  range_sigmas: 8.0
  iters: 3
  hull_clip: 0.5      # voxels outside the hull; noisy figurine 74.2 -> 69.2 % (docs/fullmodel.md)
  hull_clip_at: before
