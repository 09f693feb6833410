# Scene families of the ToF benchmark (tools/bench_tof.py). Each family of
# torchrecon.sim.tof.FAMILIES is drawn with its own seeds: `fit` seeds pick the thresholds,
# `test` seeds (never fitted on) are reported; the leave-one-family-out rows fit on every
# other family's fit seeds and report the left-out family's test seeds. `classic` is the
# former generator (random_scene: a table filling the view, an ideal sensor), bright and dark
# tables alternating, noise seed = scene seed + noise_seed_offset.
families: [edge, dark, textured, clutter, plastic, multipath]
fit_seeds: [0, 12]        # range(start, stop)
test_seeds: [100, 112]
quick_fit_seeds: [0, 4]
quick_test_seeds: [100, 104]
noise_seed_offset: 70000
classic:
  fit_seeds: [1000, 1012]
  test_seeds: [3000, 3012]
  quick_fit_seeds: [1000, 1004]
  quick_test_seeds: [3000, 3004]
  transparent_fraction_fit: 0.45
  transparent_fraction_test: 0.65
  noise_seed_offset_fit: 50000
  noise_seed_offset_test: 90000
