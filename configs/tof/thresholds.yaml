# Written by tools/bench_tof.py --fit (see docs/tof.md).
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
  open_size: 3
  close_size: 3
  close_size_dark: 5
  split_sigma: 1.5
  split_valley: 0.45
  merge_solidity: 0.88
  depth_edge: 0.04
  min_area: 40
  max_area_fraction: 0.25
  min_solidity: 0.6
  min_valid_fraction: 0.5
  min_density: 20000.0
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
checks:
  offset: 3.8721219022855577
  rotation: 1.2251688093526374
  scale: 0.0407911454568054
  between: 0.6051048848467068
  plane_angle: 8.053341113492593
  twist: 5.8227674840034265
  between_margin: 0.01
  twist_max: 60.0
reconstruct:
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
info:
  procedure: 'tools/bench_tof.py --fit: coordinate descent over the six thresholds
    minimising missed positives + 10 x accepted negatives of the whole cascade on
    the training scenes (24 check orders); ties broken toward the highest threshold;
    positives are correctly matched transparent candidates; twist < 60 deg fixed'
  training_scenes: train_scenes.yaml
  fit:
    weight_false_positive: 10.0
    n_positive: 71
    n_negative: 32
    missed_positives: 2
    accepted_negatives: 0
    per_check:
      offset:
        threshold: 3.8721219022855577
        positives_above: 0.9859154929577465
        negatives_above: 0.28125
        max_negative: 39.70556063380836
        min_positive: 2.118534783689746
      rotation:
        threshold: 1.2251688093526374
        positives_above: 0.9859154929577465
        negatives_above: 0.34375
        max_negative: 27.613407075743957
        min_positive: 0.061271843825659394
      scale:
        threshold: 0.0407911454568054
        positives_above: 0.9859154929577465
        negatives_above: 0.3125
        max_negative: 0.890426292417049
        min_positive: 0.02496642465483556
      between:
        threshold: 0.6051048848467068
        positives_above: 0.9859154929577465
        negatives_above: 0.09375
        max_negative: 1.0
        min_positive: 0.4666666666666667
      plane_angle:
        threshold: 8.053341113492593
        positives_above: 0.9859154929577465
        negatives_above: 0.375
        max_negative: 88.32452033749883
        min_positive: 2.6018527950058465
      twist:
        threshold: 5.8227674840034265
        positives_above: 0.9859154929577465
        negatives_above: 0.21875
        max_negative: 30.412771485621693
        min_positive: 1.0242496689803677
