# Training scenes for picking the thresholds (tools/bench_tof.py --fit). Disjoint from the
# test scenes: other seeds, so other objects, placements, tables and robot motions.
name: train
seed_start: 1000
count: 100
tables: [bright, dark]        # scene i uses tables[i % 2]
transparent_fraction: 0.45     # chance that an object is transparent
noise_seed_offset: 50000
