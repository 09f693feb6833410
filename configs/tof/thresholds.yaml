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
  offset: 1.8450946994583597
  rotation: 9.171066830164412
  scale: 0.01789341520465637
  between: -1.0e-06
  plane_angle: 15.246570064125828
  twist: 5.041903990911145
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
    the training scenes; ties broken by the widest margin'
  training_scenes: train_scenes.yaml
  fit:
    weight_false_positive: 10.0
    n_positive: 71
    n_negative: 30
    missed_positives: 3
    accepted_negatives: 0
    per_check:
      offset:
        threshold: 1.8450946994583597
        positives_above: 1.0
        negatives_above: 0.3
        max_negative: 40.470914299598405
        min_positive: 2.1299073332216594
      rotation:
        threshold: 9.171066830164412
        positives_above: 0.971830985915493
        negatives_above: 0.13333333333333333
        max_negative: 23.774496525133532
        min_positive: 1.2920921407578512
      scale:
        threshold: 0.01789341520465637
        positives_above: 1.0
        negatives_above: 0.4
        max_negative: 1.0389495373167827
        min_positive: 0.025033599147659236
      between:
        threshold: -1.0e-06
        positives_above: 1.0
        negatives_above: 1.0
        max_negative: 1.0
        min_positive: 0.0
      plane_angle:
        threshold: 15.246570064125828
        positives_above: 0.9859154929577465
        negatives_above: 0.13333333333333333
        max_negative: 74.04948706706638
        min_positive: 8.616128189830844
      twist:
        threshold: 5.041903990911145
        positives_above: 0.971830985915493
        negatives_above: 0.23333333333333334
        max_negative: 32.34408531658906
        min_positive: -1000000000.0
