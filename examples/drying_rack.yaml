# A drying rack in place of the paper's hanger: two parallel bars 20 cm apart
# at 1 m, on four posts, above the floor (metres). Keys left out take the
# paper-text preset's values (Config()'s defaults); `hangnet config --preset
# paper-text` prints them all.
scene:
  primitives:
    - {kind: plane, point: [0, 0, 0], normal: [0, 0, 1]}
    - {kind: capsule, start: [-0.1, -0.5, 1.0], end: [-0.1, 0.5, 1.0], radius: 0.01}
    - {kind: capsule, start: [0.1, -0.5, 1.0], end: [0.1, 0.5, 1.0], radius: 0.01}
    - {kind: capsule, start: [-0.1, -0.5, 0.0], end: [-0.1, -0.5, 1.0], radius: 0.015}
    - {kind: capsule, start: [-0.1, 0.5, 0.0], end: [-0.1, 0.5, 1.0], radius: 0.015}
    - {kind: capsule, start: [0.1, -0.5, 0.0], end: [0.1, -0.5, 1.0], radius: 0.015}
    - {kind: capsule, start: [0.1, 0.5, 0.0], end: [0.1, 0.5, 1.0], radius: 0.015}
sampling:
  # Held between the two bars' planes, anywhere along them.
  pin_mean: [0.0, 0.0, 1.5]
  pin_std: [0.1, 0.4, 0.2]
