# A hand-written ToF scene (torchrecon simulate-tof --scene configs/tof/example_scene.yaml).
# World frame: z up, table top at z = 0, metres.
name: example
table: {albedo: 0.7, texture: 0.03}
objects:
  - {kind: glass, center: [0.72, -0.1], radius: 0.035, height: 0.12}
  - {kind: wine_glass, center: [0.82, 0.1]}
  - {kind: cup, center: [0.62, 0.08], albedo: 0.8}
  - {kind: patch, center: [0.66, -0.2], size: [0.08, 0.06], albedo: 0.1}
views: {target: [0.75, 0.0, 0.0], distance: 0.62, height: 0.5, lateral: 0.25}
