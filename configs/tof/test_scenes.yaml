# Held-out test scenes for the benchmark (tools/bench_tof.py default): the paper's Table I and
# Fig. 12. Same generator as train_scenes.yaml, seeds disjoint from it and from
# test_scenes_2000.yaml; not looked at while the method or the thresholds were developed.
name: test_fresh
seed_start: 3000
count: 90
tables: [bright, dark]
transparent_fraction: 0.65
noise_seed_offset: 90000
