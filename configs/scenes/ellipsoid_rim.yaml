# A tilted ellipsoid of fused silica (IOR 1.45), off the optical axis, totally internally
# reflected rays followed (tir: follow; the sphere scenes drop them), with a monitor
# that fills the camera's whole view behind the object, rim included (as sphere_rim.yaml: a
# 0.6 m monitor about 0.05 m behind the object's back). The matting benchmark's held-out
# rim-filling scene: no solver setting was chosen on it. Trace it with Scene.trace_footprints
# (dense, adaptively supersampled pixel footprints).
name: ellipsoid_rim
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
  - name: egg
    shape:
      type: ellipsoid
      center: [0.012, 0.0, 0.105]
      radii: [0.042, 0.034, 0.056]
      rotation: [0.0, 0.15, 0.2]     # axis-angle (rad), local-to-world
    ior: 1.45
    absorption: 0.0
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: follow
max_bounces: 8
