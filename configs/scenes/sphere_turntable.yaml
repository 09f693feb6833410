# The glass sphere with two monitor positions on a turntable seen from the front and from the
# back (0 and 180 degrees): the capture from which `torchrecon surface` recovers both surfaces
# (docs/recipes.md). The camera is small (128 x 128, narrow field of view) so the whole recipe
# runs in minutes.
name: sphere_turntable
rig:
  camera: {width: 128, height: 128, fov_x: 0.25}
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
    brightness: 0.9
  monitor_positions: [0.0, 0.05]
  turntable:
    axis_point: [0.0, 0.0, 0.1]
    axis_dir: [0.0, 0.0, 1.0]
    angles: [0.0, 3.141592653589793]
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
