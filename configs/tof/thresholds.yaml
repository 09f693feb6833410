# Written by tools/bench_tof.py --fit (see docs/tof.md); info.benchmark added after the
# final run of tools/bench_tof.py --threads 1.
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
  defect_depth: 3.0
  defect_gain: 0.04
  defect_min_fraction: 0.15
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
  rotation: 0.6634218206681226
  scale: 0.0407911454568054
  between: 0.6051048848467068
  plane_angle: 19.021676244744512
  twist: 1.6784759615910103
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
    n_positive: 79
    n_negative: 34
    missed_positives: 1
    accepted_negatives: 0
    per_check:
      offset:
        threshold: 3.8721219022855577
        positives_above: 1.0
        negatives_above: 0.29411764705882354
        max_negative: 39.70556063380836
        min_positive: 4.132571199494811
      rotation:
        threshold: 0.6634218206681226
        positives_above: 0.9873417721518988
        negatives_above: 0.5294117647058824
        max_negative: 27.613407075743957
        min_positive: 0.2785421468663134
      scale:
        threshold: 0.0407911454568054
        positives_above: 1.0
        negatives_above: 0.3235294117647059
        max_negative: 1.224565912122567
        min_positive: 0.05370234155368425
      between:
        threshold: 0.6051048848467068
        positives_above: 1.0
        negatives_above: 0.08823529411764706
        max_negative: 1.0
        min_positive: 0.6807980049875312
      plane_angle:
        threshold: 19.021676244744512
        positives_above: 0.9873417721518988
        negatives_above: 0.11764705882352941
        max_negative: 88.32452033749883
        min_positive: 4.367327779340961
      twist:
        threshold: 1.6784759615910103
        positives_above: 1.0
        negatives_above: 0.5588235294117647
        max_negative: 30.412771485621693
        min_positive: 1.7254653331450136
  benchmark:
    command: python tools/bench_tof.py --threads 1
    held_out_test:
      scenes: test_scenes.yaml (seeds 3000-3089, 90 scenes, 45 bright / 45 dark)
      transparent_detected: 99/121 = 81.8% (target >= 80%)
      opaque_classified_transparent: 0/63 = 0.0% (target 0%)
      background_candidates_as_transparent: 0/13 (target 0)
      median_centroid_error_cm: 0.29 (target <= 1.5)
      median_height_error_cm: 0.21 (target <= 2)
      time_per_pair_median_s: 0.56 (target <= 0.5; 1 thread, shared machine, load
        average 4.6-5.5)
    former_test_no_longer_unseen:
      scenes: test_scenes_2000.yaml (seeds 2000-2089; inspected during development,
        optimistic)
      transparent_detected: 90/106 = 84.9%
      opaque_classified_transparent: 0/72 = 0.0%
      background_candidates_as_transparent: 1/17
      median_centroid_error_cm: '0.37'
      median_height_error_cm: '0.24'
      time_per_pair_median_s: '0.61'
