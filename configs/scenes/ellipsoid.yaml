# A glass ellipsoid (IOR 1.5), tilted, with two monitor positions (the second 0.05 m further
# back along the monitor normal) as the surface-reconstruction stage needs.
name: ellipsoid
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
objects:
  - name: egg
    shape:
      type: ellipsoid
      center: [0.0, 0.0, 0.1]
      radii: [0.045, 0.035, 0.06]
      rotation: [0.0, 0.3, 0.2]     # axis-angle (rad), local-to-world
    ior: 1.5
    absorption: 0.0
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: drop
max_bounces: 8
