# The sphere scene at the matting benchmark settings: 640x480 camera, 1024x1024 monitor.
name: sphere_640
rig:
  camera: {width: 640, height: 480, fov_x: 0.40}
  cameras:
    - {name: cam0, eye: [0.0, -0.6, 0.1], target: [0.0, 0.0, 0.1], up: [0.0, 0.0, 1.0]}
  monitor:
    n_rows: 1024
    n_cols: 1024
    width_m: 0.4
    height_m: 0.4
    center: [0.0, 0.15, 0.1]
    normal: [0.0, 1.0, 0.0]
    up: [0.0, 0.0, 1.0]
    gamma: 2.2
    brightness: 0.9   # exposure: the monitor white reads 0.9, headroom for noise (no clipping)
  monitor_positions: [0.0]
objects:
  - name: ball
    shape: {type: sphere, center: [0.0, 0.0, 0.1], radius: 0.05}
    ior: 1.5
    absorption: 0.0
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: drop
max_bounces: 8
