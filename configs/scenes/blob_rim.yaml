# The non-convex bumpy blob (5120-face mesh made deterministically at load time) with a monitor
# that fills the camera's whole view behind the object, rim included (as sphere_rim.yaml: a
# 0.6 m monitor 0.1 m behind the blob's centre). Matting benchmark scene; trace it with
# Scene.trace_footprints (dense, adaptively supersampled pixel footprints).
name: blob_rim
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
  - name: blob
    shape: {type: blob, center: [0.0, 0.0, 0.1], radius: 0.05, amplitude: 0.25, frequency: 3, subdivisions: 4, seed: 7}
    ior: 1.5
    absorption: [0.5, 0.3, 0.1]  # 1/m per channel: a faint yellow tint
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: drop
max_bounces: 8
