# A randomised virtual-lab dataset at 128 x 128 (DatasetConfig fields, docs/learning.md).
# torchrecon dataset make configs/datasets/default.yaml --n 512 --out data/default --workers 2
format: torchrecon.dataset_config
version: 1
size: 128
shard_size: 16
seed: 0
families: [waves, superquadric]   # 'harmonic' is kept out for held-out tests
radius: [0.03, 0.045]
wave_amplitude: [0.05, 0.25]
wave_frequency: [1.5, 3.5]
sq_exponent: [0.6, 1.4]
sq_aspect: [0.6, 1.0]
center_jitter: 0.005
ior: [1.4, 1.7]
absorption: [0.0, 20.0]
camera_distance: [0.55, 0.65]
camera_elevation_deg: [-5.0, 5.0]
monitor_distance: [0.17, 0.23]
monitor_shift: [0.08, 0.12]
noise_px: [0.0, 1.0]
n_march: 32
