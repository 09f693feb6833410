# A flint-glass sphere with a per-channel IOR (red < green < blue): colour fringes at the rim.
name: dispersion
rig: ../rigs/default.yaml
objects:
  - name: ball
    shape: {type: sphere, center: [0.0, 0.0, 0.1], radius: 0.05}
    ior: [1.60, 1.62, 1.65]
    absorption: 0.0
ambient: [0.0, 0.0, 0.0]
noise_sigma: 0.005
supersample: 2
tir: follow
max_bounces: 8
