# Test scenes for the benchmark (tools/bench_tof.py): the paper's Table I and Fig. 12.
# 1-3 objects per scene, bright and dark tables, seeds disjoint from train_scenes.yaml.
name: test
seed_start: 2000
count: 90
tables: [bright, dark]
transparent_fraction: 0.65
noise_seed_offset: 70000
