# A 3D formation of our design: 8 agents near the corners of a 3 x 2.4 x 1.6 box, perturbed so
# the shape is generic; the complete graph minus its 4 longest edges (the box diagonals), which is
# universally rigid (PSD route). Modes include rotations about all three axes.
name: cage3d
description: 8-agent generic 3D box, K8 minus the 4 body diagonals
dimension: 3
reference:
  - [-1.44, -1.0, -0.66]   # 1
  - [-1.64, -1.3, 0.99]   # 2
  - [-1.75, 1.36, -0.65]   # 3
  - [-1.52, 1.1, 0.69]   # 4
  - [1.38, -1.23, -0.8]   # 5
  - [1.53, -0.95, 0.95]   # 6
  - [1.56, 1.44, -0.94]   # 7
  - [1.33, 1.26, 0.57]   # 8
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [1, 6], [1, 7], [1, 8], [2, 3], [2, 4], [2, 5], [2, 6], [2, 8], [3, 4], [3, 7], [3, 8], [4, 6], [4, 7], [4, 8], [5, 6], [5, 7], [5, 8], [6, 7], [6, 8], [7, 8]]
modes:
  yaw:
    description: rotation about z at 0.2 rad/s
    kappa: {rz: 0.2}
  pitch:
    description: rotation about y at 0.2 rad/s
    kappa: {ry: 0.2}
  roll:
    description: rotation about x at 0.2 rad/s
    kappa: {rx: 0.2}
  tumble:
    description: rotation at 0.2 rad/s about the axis (1, 1, 1) through agent 1 (escort)
    preset: escort
    agent: 1
    omega: [0.1155, 0.1155, 0.1155]
  consensus:
    preset: consensus
    rate: 0.1
  climb:
    description: translate up at 0.5 m/s while shearing slowly
    kappa: {t3: 0.5, sxz: 0.05}
  travel:
    preset: travel
    direction: [1, 1, 0]
    speed: 1.0
  breathe:
    description: expand along x, contract along y
    kappa: {stretch1: 0.1}
  hold:
    preset: hold
