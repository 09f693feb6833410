# A (2, 3) glass torus knot, 10240 faces, made at load time; strongly non-convex.
name: torus_knot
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
  monitor_positions: [0.0]
  turntable:
    axis_point: [0.0, 0.0, 0.1]
    axis_dir: [0.0, 0.0, 1.0]
    n_angles: 8
objects:
  - name: knot
    shape: {type: torus_knot, center: [0.0, 0.0, 0.1], rotation: [1.5708, 0.0, 0.0], p: 2, q: 3, radius: 0.06, tube: 0.012, n_u: 256, n_v: 20}
    ior: 1.5
    absorption: 0.0
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: drop
max_bounces: 12
