# The same 8 points and the same edge list as configs/paper8.yaml, with Zhao's labelling
# (paper-notes §2): p1 = (2, 0), p2..p7 = (1, 1), (1, -1), (0, 1), (0, -1), (-1, 1), (-1, -1),
# p8 = (-2, 0). This labelling is universally rigid, so the PSD route applies.
name: zhao8
description: paper8's points and edges with Zhao's labelling (universally rigid)
dimension: 2
reference:
  - [2, 0]
  - [1, 1]
  - [1, -1]
  - [0, 1]
  - [0, -1]
  - [-1, 1]
  - [-1, -1]
  - [-2, 0]
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 4], [2, 7], [3, 5],
        [3, 6], [4, 5], [4, 6], [5, 7], [6, 8], [7, 8], [4, 8], [5, 8]]
modes:
  consensus:
    description: shaped consensus (spiral rendezvous onto the centroid)
    kappa: {s: -1, r: -1}
    scale: 0.2
  rotate:
    kappa: {r: 0.2}
  escort:
    description: orbit agent 4 (at (0, 1)) at 0.2 rad/s
    preset: escort
    agent: 4
    omega: 0.2
  coverage:
    preset: coverage
    rate: 0.05
  shear:
    preset: shear
    rate: 0.2
  stretch:
    kappa: {stretch: 0.1}
  travel:
    preset: travel
    direction: [1, 1]
    speed: 0.5
  hold:
    preset: hold
