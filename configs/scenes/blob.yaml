# A non-convex bumpy blob (5120-face mesh made deterministically at load time) on a
# turntable with 8 angles about the vertical axis through its centre.
name: blob
rig:
  camera: {width: 320, height: 240, fov_x: 0.40}
  cameras:
    - {name: cam0, eye: [0.0, -0.6, 0.1], target: [0.0, 0.0, 0.1], up: [0.0, 0.0, 1.0]}
  monitor:
    n_rows: 512
    n_cols: 512
    width_m: 0.4
    height_m: 0.4
    center: [0.0, 0.15, 0.1]
    normal: [0.0, 1.0, 0.0]
    up: [0.0, 0.0, 1.0]
    gamma: 2.2
    brightness: 0.9   # exposure: the monitor white reads 0.9, headroom for noise (no clipping)
  monitor_positions: [0.0, 0.05]
  turntable:
    axis_point: [0.0, 0.0, 0.1]
    axis_dir: [0.0, 0.0, 1.0]
    n_angles: 8                  # angles 2 pi k / 8; or give `angles: [...]` in radians
objects:
  - name: blob
    shape: {type: blob, center: [0.0, 0.0, 0.1], radius: 0.05, amplitude: 0.25, frequency: 3, subdivisions: 4, seed: 7}
    ior: 1.5
    absorption: [0.5, 0.3, 0.1]  # 1/m per channel: a faint yellow tint
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: drop
max_bounces: 8
