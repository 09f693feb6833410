# The default virtual rig: world z up, the table top at z = 0, the object near (0, 0, 0.1).
# One camera 0.6 m in front of the object looking along +y; a 0.4 m monitor 0.15 m behind
# it (a glass sphere of radius 0.05 then shows it inverted and magnified 1.67 times).
# Units: metres, radians. Every field is described in docs/virtual_lab.md.
camera:              # defaults shared by every entry of `cameras`
  width: 320
  height: 240
  fov_x: 0.40        # horizontal field of view (rad)
cameras:
  - name: cam0
    eye: [0.0, -0.6, 0.1]
    target: [0.0, 0.0, 0.1]
    up: [0.0, 0.0, 1.0]
monitor:
  n_rows: 512
  n_cols: 512
  width_m: 0.4
  height_m: 0.4
  center: [0.0, 0.15, 0.1]
  normal: [0.0, 1.0, 0.0]   # +z of the monitor frame, pointing away from the camera
  up: [0.0, 0.0, 1.0]       # world direction of the top edge of the screen
  gamma: 2.2
  brightness: 0.9   # exposure: the monitor white reads 0.9, headroom for noise (no clipping)
monitor_positions: [0.0]    # offsets (m) along the monitor normal; position 0 first
turntable: null
