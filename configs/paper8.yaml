# The paper's 8-agent example (de Marina, Jimenez Castellanos, Yao, arXiv 2104.03412, Sec. V):
# shape and the 15 edges exactly as printed. As printed it has no PSD stress (paper-notes §2), so
# `swarmctl design` takes the diagonal-gain (K) route; configs/zhao8.yaml is the relabelling that
# is universally rigid.
name: paper8
description: the paper's 8-agent example as printed (globally, not universally, rigid)
dimension: 2
reference:
  - [-1, 1]   # 1
  - [0, 1]    # 2
  - [1, 1]    # 3
  - [2, 0]    # 4
  - [1, -1]   # 5
  - [0, -1]   # 6
  - [-1, -1]  # 7
  - [-2, 0]   # 8
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 4], [2, 7], [3, 5],
        [3, 6], [4, 5], [4, 6], [5, 7], [6, 8], [7, 8], [4, 8], [5, 8]]
modes:
  aff1:
    description: "Fig. aff1, shaped consensus: kappa_s = kappa_r = -1 (inward spiral)"
    kappa: {s: -1, r: -1}
  aff2:
    description: "Fig. aff2, area coverage: kappa_s = kappa_r = kappa_t1 = 1 (expanding spiral about (-0.5, 0.5))"
    kappa: {s: 1, r: 1, t1: 1}
  aff3:
    description: "Fig. aff3, escort agent 2: kappa_r = kappa_t1 = 1"
    kappa: {r: 1, t1: 1}
  aff4:
    description: "Fig. aff4, shearing: kappa_s1 = 1 (agents 4 and 8 stop)"
    kappa: {s1: 1}
  consensus:
    description: slow shaped consensus
    preset: consensus
    rate: 0.2
  escort:
    description: orbit agent 2 at 0.2 rad/s (same motion as aff3, slower)
    preset: escort
    agent: 2
    omega: 0.2
  coverage:
    description: slow area coverage
    preset: coverage
    rate: 0.05
  hold:
    preset: hold
