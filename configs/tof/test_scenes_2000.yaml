# Former test scenes (seeds 2000-2089), kept as a secondary row of the benchmark
# (tools/bench_tof.py --also). NO LONGER UNSEEN: their failures were inspected while the
# method was developed, so their numbers are optimistic.
name: test_2000_seen
seed_start: 2000
count: 90
tables: [bright, dark]
transparent_fraction: 0.65
noise_seed_offset: 70000
