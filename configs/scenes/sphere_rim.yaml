# The glass sphere with a monitor that fills the camera's whole view behind the object, rim
# included: a 0.6 m monitor 0.05 m behind the sphere's back (its light reaches the rim pixels,
# whose rays leave the sphere deflected by up to ~70 degrees). Matting benchmark scene; trace it
# with Scene.trace_footprints (dense, adaptively supersampled pixel footprints).
name: sphere_rim
rig:
  camera: {width: 640, height: 480, fov_x: 0.40}
  cameras:
    - {name: cam0, eye: [0.0, -0.6, 0.1], target: [0.0, 0.0, 0.1], up: [0.0, 0.0, 1.0]}
  monitor:
    n_rows: 1024
    n_cols: 1024
    width_m: 0.6
    height_m: 0.6
    center: [0.0, 0.1, 0.1]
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
