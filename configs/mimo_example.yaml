# A MIMO network (Section IV): four heterogeneous affine agents x' = f(x) + G(x) u, y = h(x) in R^2,
# two with m_i = 2 inputs and two with m_i = 3, on a fixed directed graph with a spanning tree.
#
# Each agent is input-output decoupled by u = Pi^T (Pi Pi^T)^-1 (u_check - alpha_check)
# (eq. mimo-aff-decoupled-ctlr; the minimum-norm input when m_i > p), after which output channel l is a
# SISO consensus problem of its own, with network relative degree r_l = max_i r_il:
#
# | agent  | n | m | h          | (r_i1, r_i2) | Pi_i (decoupling matrix)                    |
# |--------|---|---|------------|--------------|---------------------------------------------|
# | agent1 | 3 | 2 | (x1, x3)   | (2, 1)       | [[1, sin(x1)/2], [0.3, 1]]                  |
# | agent2 | 4 | 3 | (x1, x3)   | (2, 1)       | [[1, 0, 0.5], [0, 1, 1 + 0.2 x2^2]]         |
# | agent3 | 2 | 2 | (x1, x2)   | (1, 1)       | [[1 + cos(x2)/2, 0.2], [0, 1]]              |
# | agent4 | 3 | 3 | (x1, x2)   | (1, 2)       | [[1, 0, 0.5], [0, 1 + 0.3 cos(x1), 1]]      |
#
# r_1 = r_2 = 2. agent2 has one internal state (eta = x4, x4' = -x4 + 0.2 u1 + u3). Channel 1 uses the
# closed loop s (s + 0.5), channel 2 s (s + 4) (design.channels). Graph: roots agent1 and agent2 (who
# listen to each other); Laplacian eigenvalues {0, 3, 3 - sqrt 2, 3 + sqrt 2}, so lambda_min(L) = 1.586.
# Rank-1 gains, mu = q1 = r_hat = 1: predicted speeds min(mu lambda_min(L), lambda_min(-A_l)):
# channel 1 min(1.586, 0.5) = 0.5/s, channel 2 min(1.586, 4) = 1.586/s.
name: mimo_example
description: "Sec. IV: 4 MIMO affine agents (p = 2, m_i = 2 or 3), input-output decoupling, per-channel rank-1 design"
agents:
  - name: agent1
    states: [x1, x2, x3]
    f: ["x2", "-x1 - x2**3 + x3", "-x3"]
    g: [["0", "0"], ["1", "0.5*sin(x1)"], ["0.3", "1"]]
    h: ["x1", "x3"]
    x0: [1.0, 0.0, -0.5]
  - name: agent2
    states: [x1, x2, x3, x4]
    f: ["x2", "-sin(x1) - x2 + x4", "-x3 + x1*x4", "-x4"]
    g: [["0", "0", "0"], ["1", "0", "0.5"], ["0", "1", "1 + 0.2*x2**2"], ["0.2", "0", "1"]]
    h: ["x1", "x3"]
    x0: [-0.6, 0.3, 0.8, 0.1]
  - name: agent3
    states: [x1, x2]
    f: ["-x1 + x2**2", "x1 - x2"]
    g: [["1 + 0.5*cos(x2)", "0.2"], ["0", "1"]]
    h: ["x1", "x2"]
    x0: [0.4, 1.2]
  - name: agent4
    states: [x1, x2, x3]
    f: ["-x1 + x3", "x3", "-x2 - x3"]
    g: [["1", "0", "0.5"], ["0", "0", "0"], ["0", "1 + 0.3*cos(x1)", "1"]]
    h: ["x1", "x2"]
    x0: [-1.1, -0.7, 0.2]
design:
  channels:
    - poles: [-0.5]     # channel 1 (y_1): s (s + 0.5), nu_1 = [0.5, 1]
    - poles: [-4.0]     # channel 2 (y_2): s (s + 4), nu_2 = [4, 1]
  mu: 1.0
  q1: 1.0
  r_hat: 1.0
  gain: rank1
topology:
  graphs:
    - name: G
      edges:
        - [agent1, agent2, 2.0]
        - [agent2, agent1, 1.0]
        - [agent3, agent1, 2.0]
        - [agent3, agent4, 1.0]
        - [agent4, agent3, 2.0]
        - [agent4, agent2, 1.0]
simulation:
  T: 12.0
  h: 0.01
  substeps: 4
  seed: 0
