# Written by tools/bench_tof.py --fit (see docs/tof.md).
format: torchrecon.tof_config
version: 1
segment:
  background_size: 41
  ratio_max: 0.82
  ratio_max_dark: 0.85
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
  offset: 6.250493260011812
  rotation: 9.072329632923807
  scale: 0.03442707594110461
  between: -1.0e-06
  plane_angle: 10.857514585596281
  twist: 7.7406934222733925
  between_margin: 0.01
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
    the training scenes; ties broken by the widest margin'
  training_scenes: train_scenes.yaml
  fit:
    weight_false_positive: 10.0
    n_positive: 47
    n_negative: 17
    missed_positives: 6
    accepted_negatives: 0
    per_check:
      offset:
        threshold: 6.250493260011812
        positives_above: 0.8723404255319149
        negatives_above: 0.17647058823529413
        max_negative: 27.953016623753598
        min_positive: 4.055360759606526
      rotation:
        threshold: 9.072329632923807
        positives_above: 1.0
        negatives_above: 0.11764705882352941
        max_negative: 16.415750589394666
        min_positive: 11.802080260863688
      scale:
        threshold: 0.03442707594110461
        positives_above: 1.0
        negatives_above: 0.4117647058823529
        max_negative: 0.36705468335824787
        min_positive: 0.04942082613848808
      between:
        threshold: -1.0e-06
        positives_above: 1.0
        negatives_above: 1.0
        max_negative: 1.0
        min_positive: 0.0
      plane_angle:
        threshold: 10.857514585596281
        positives_above: 1.0
        negatives_above: 0.17647058823529413
        max_negative: 87.1532429868064
        min_positive: 13.906627192584049
      twist:
        threshold: 7.7406934222733925
        positives_above: 1.0
        negatives_above: 0.35294117647058826
        max_negative: 164.92702318990885
        min_positive: 10.164787872863092
