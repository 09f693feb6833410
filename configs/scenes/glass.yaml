# A drinking glass (hollow cylinder with a bottom, IOR 1.5, slightly green) standing on a grey
# table (0.2 mm above it, so the table is seen through the bottom); the monitor stands behind
# it. Rays through the glass cross up to four walls.
name: glass
rig:
  camera: {width: 320, height: 240, fov_x: 0.45}
  cameras:
    - {name: cam0, eye: [0.0, -0.6, 0.12], target: [0.0, 0.0, 0.07], up: [0.0, 0.0, 1.0]}
  monitor:
    n_rows: 512
    n_cols: 512
    width_m: 0.4
    height_m: 0.4
    center: [0.0, 0.2, 0.15]
    normal: [0.0, 1.0, 0.0]
    up: [0.0, 0.0, 1.0]
    gamma: 2.2
    brightness: 0.9   # exposure: the monitor white reads 0.9, headroom for noise (no clipping)
  monitor_positions: [0.0, 0.05]
  turntable:
    axis_point: [0.0, 0.0, 0.0]
    axis_dir: [0.0, 0.0, 1.0]
    n_angles: 8
objects:
  - name: glass
    shape: {type: glass, base: [0.0, 0.0, 0.0002], axis: [0.0, 0.0, 1.0], radius: 0.035, inner_radius: 0.032, height: 0.11, bottom: 0.008}
    ior: 1.5
    absorption: [2.0, 0.5, 2.0]
opaque:
  - name: table
    shape: {type: plane, point: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0]}
    color: [0.25, 0.22, 0.2]
ambient: [0.01, 0.01, 0.01]
noise_sigma: 0.005
supersample: 2
tir: drop
max_bounces: 10
