# FullModelSettings preset "combined" (torchrecon fullmodel INPUT --config
# configs/fullmodel/combined.yaml; python tools/bench_fullmodel.py --config
# configs/fullmodel/combined.yaml): the combined setting measured at the issue's size (72 views
# of 256 x 256, 128^3 grid; docs/fullmodel.md, "The combined setting as one preset"):
# 2 estimated pairs and 4 extra ones at their index, the extra pairs' ratio and excess tests,
# one index where the estimated pairs disagree, the hold on the hull where no pair point is
# near with its move rules, the consolidation's clusters re-centred, one round.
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
