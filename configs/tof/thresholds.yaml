# Written by tools/bench_tof.py --fit / --train-classifier (see docs/tof.md).
format: torchrecon.tof_config
version: 1
segment:
  background_size: 41
  ratio_max: 0.82
  ratio_max_dark: 0.85
  ratio_grow: 0.85
  ratio_grow_dark: 0.85
  dark_mean: 0.12
  pyramid_overlap: 0.3
  pyramid_trim: true
  pyramid_keep: 0.3
  open_size: 3
  close_size: 3
  close_size_dark: 5
  split_sigma: 1.5
  split_valley: 0.45
  merge_solidity: 0.88
  defect_depth: 3.0
  defect_gain: 0.04
  defect_min_fraction: 0.15
  depth_edge: 0.04
  min_area: 40
  max_area_fraction: 0.25
  min_solidity: 0.6
  min_valid_fraction: 0.5
  min_density: 20000.0
table:
  inlier_distance: 0.015
  min_inlier_fraction: 0.2
  iterations: 96
  seed: 0
  beyond_depth: 0.05
  beyond_fraction: 0.5
  object_height: 0.025
  max_shadow_height: 0.025
  pose_angle: 4.0
  pose_distance: 0.03
  min_valid_fraction: 0.2
  edge_spread: 0.04
  support_margin: 2
match:
  search_radius: 45.0
  template_margin: 3
  ecc_iterations: 60
  ecc_epsilon: 1.0e-05
  ecc_blur: 3
  min_ecc: 0.5
  min_overlap: 0.5
  min_inside: 0.6
  max_corr_dist: 2.0
  min_correspondences: 20
  template_search: true
  in_place_shift: 2.0
  min_warped_area: 40
  unsegmented_match: true
  min_mask_ecc: 0.8
  table_plane: true
  split_by_view2: true
  in_place_table: true
  centroid_gap_tie: 0.02
  max_centroid_below: 0.04
  grow_omitted: true
  outline_band: 5
  outline_max_gap: 0.03
  workers: 0
  view2_on_table: false
  low_ecc_max_gap: 0.02
  min_ecc_low: 0.2
  low_ecc_band: true
  footprint_heights: [0.03, 0.06, 0.09, 0.12]
  one_to_one_shared: 0.5
checks:
  offset: 2.0
  rotation: 1.0
  scale: 0.03
  between: 0.5
  plane_angle: 10.0
  twist: 2.0
  between_margin: 0.01
  twist_max: 60.0
  twist_max_about_normal: true
reconstruct:
  max_albedo_ratio: 0.9
  max_gap: 0.015
  ring: 8
  search_xy: 0.05
  radius_range:
  - 0.015
  - 0.07
  height_range:
  - 0.03
  - 0.3
  grid_xy: 9
  grid_r: 6
  grid_h: 8
  pixel_stride: 2
  max_centroid_above_top: 0.06
  refuse_framed_at_radius_bound: true
  refuse_framed_at_height_bound: false
  refuse_part_at_radius_bound: false
  refuse_table_edge_at_radius_bound: 1.0
  max_detection_height: 0.01
classify:
  min_probability: 0.3
  mean:
  - 2.3505751008481015
  - 2.427089149380351
  - -1.9592616446633098
  - 0.7663291741616041
  - 3.631208579405955
  - 2.9235053319903423
  - 0.9428571428571428
  - 0.911682245308429
  - 0.9222893595387978
  - 0.5709742333207811
  - 0.8826840382154634
  - 0.9907142309209822
  - 6.160375720144791
  std:
  - 0.7612969698113745
  - 1.3741592577886979
  - 0.7263742239264827
  - 0.338669768367012
  - 1.284447267113615
  - 0.7184343464712947
  - 0.23322865260427247
  - 0.10699922187123989
  - 0.09446959785118114
  - 0.13250809637703734
  - 0.0841984934704705
  - 0.016553183055559185
  - 0.9637392008952577
  weight:
  - -0.37247717455930707
  - 1.1370299988188586
  - 0.20967362666933503
  - 0.9221045821568926
  - 0.6772520291132643
  - -0.4477285944880583
  - 0.6103293942340822
  - -0.7843824043450975
  - -0.05172788346859809
  - -1.5529656697076828
  - 0.9563583835799692
  - -0.6196664207094176
  - 1.5691665524080436
  bias: 0.4455951088429443
  info:
    procedure: 'tools/bench_tof.py --train-classifier: logistic regression (torchrecon.tof.classify.train_classifier)
      on the features of the matched candidates of the fit seeds of every family of
      configs/tof/families.yaml and classic; positives: per transparent instance its
      largest candidate matched to the same object; negatives: every matched opaque
      and background candidate'
    fit_scenes: families.yaml, fit seeds
    weight_negative: 10.0
    l2: 0.01
    seed: 0
    n_positive: 69
    n_negative: 36
info:
  mode: physics
  checks: 'torchrecon.tof.checks.physical_thresholds(): from the noise of an opaque
    surface, not fitted (docs/tof.md, Thresholds); the fit below is reported for comparison
    only'
  procedure: 'tools/bench_tof.py --fit: coordinate descent over the six thresholds
    minimising missed positives + 10 x accepted negatives of the whole cascade on
    the fit seeds of every family of configs/tof/families.yaml (24 check orders);
    ties broken toward the highest threshold; positives are correctly matched transparent
    candidates; twist < 60 deg fixed'
  fit_scenes: families.yaml, fit seeds (quick)
  fit:
    weight_false_positive: 10.0
    n_positive: 20
    n_negative: 14
    missed_positives: 2
    accepted_negatives: 0
    per_check:
      offset:
        threshold: 1.7101680259774885
        positives_above: 1.0
        negatives_above: 0.7857142857142857
        max_negative: 41.875085334427816
        min_positive: 2.089157910881671
      rotation:
        threshold: 11.389637800490487
        positives_above: 0.95
        negatives_above: 0.5
        max_negative: 41.640404734333494
        min_positive: 1.4051964713611722
      scale:
        threshold: 0.02668698012068149
        positives_above: 1.0
        negatives_above: 0.7857142857142857
        max_negative: 0.5563584641755999
        min_positive: 0.02958482146063135
      between:
        threshold: 0.5541699709225483
        positives_above: 0.95
        negatives_above: 0.35714285714285715
        max_negative: 1.0
        min_positive: 0.2331511839708561
      plane_angle:
        threshold: 64.5098821068255
        positives_above: 0.9
        negatives_above: 0.2857142857142857
        max_negative: 89.01900627264962
        min_positive: 19.36841379693598
      twist:
        threshold: 9.008903193865443
        positives_above: 0.95
        negatives_above: 0.6428571428571429
        max_negative: 55.203245807918606
        min_positive: 7.550499306091027
