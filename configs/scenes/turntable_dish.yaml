# A solid glass dish (a 9 cm cylinder, 4 cm thick) with a bowl-shaped hollow pressed into one
# face (6.6 cm wide, 1.6 cm deep), stood up (its axis horizontal) with the hollow facing the
# camera at turntable angle 0: a concavity no silhouette sees, and the rays that see it enter
# through the hollow and leave through the flat face opposite, which the view 180 degrees
# away sees: two refractions, as the two-surface method assumes.
# Turntable scene of the full-model stage (docs/virtual_lab.md, "Turntable scenes"): 72 views
# about a vertical axis through the object, a 256 x 256 camera 0.6 m away looking down by 15
# degrees, a 0.7 m monitor (896 px) facing it 0.15 m behind the object, at two positions
# (+0.06 m along its normal).
name: turntable_dish
rig:
  camera: {width: 256, height: 256, fov_x: 0.30}
  cameras:
    - {name: cam0, eye: [0.0, -0.579555, 0.155291], target: [0.0, 0.0, 0.0], up: [0.0, 0.0, 1.0]}
  monitor:
    n_rows: 896
    n_cols: 896
    width_m: 0.7
    height_m: 0.7
    center: [0.0, 0.144889, -0.038823]
    normal: [0.0, 0.965926, -0.258819]
    up: [0.0, 0.0, 1.0]
    gamma: 2.2
    brightness: 0.9   # exposure: the monitor white reads 0.9, headroom for noise (no clipping)
  monitor_positions: [0.0, 0.06]
  turntable:
    axis_point: [0.0, 0.0, 0.0]
    axis_dir: [0.0, 0.0, 1.0]
    n_angles: 72
objects:
  - name: dish
    shape: {type: dish, radius: 0.045, height: 0.04, hollow_radius: 0.033, hollow_depth: 0.016, rotation: [1.5707963267948966, 0.0, 0.0], seed: 0, wobble: 0.01}
    ior: 1.5
    absorption: 0.0
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 1
tir: drop
max_bounces: 16
