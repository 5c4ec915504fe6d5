# A mixed network (Thm 3): three of the paper's affine agents and two agents whose input enters
# NON-affinely, x' = f(x, u) (no g), handled by input augmentation: u becomes a state, w = u' the new input.
#
# * agent4 (general): x1' = x2, x2' = -x1 - x2 + u + u^3/3, y = x1. Definition 2: d/du L_f h = 0,
#   d/du L_f^2 h = 1 + u^2 != 0, so r_4 = 2 and the augmented agent [x1, x2, u] has relative degree 3.
# * agent5 (general): x1' = -x1 + u + sin(u)/2, y = x1: d/du L_f h = 1 + cos(u)/2 >= 1/2, r_5 = 1,
#   augmented relative degree 2.
# * agents 1-3: the paper's agents 1, 2, 3 (affine, r = 2, 2, 3).
# The network relative degree is r = max(2, 2, 3, 3, 2) = 3; every agent gets the closed loop with poles
# 0, -1, -2 (b = [2, 3]). Graph and initial states as in paper_fixed.yaml (roots agent1 and agent2,
# Re lambda_min(L) = 1.5): predicted speed min(1.5 mu sqrt(q1 r_hat) B^T nu, lambda_min(-A)) = 1.0.
# u0 is the initial plant input u_i(0) of a general agent (default 0).
name: mixed_general
description: "Thm 3: 3 affine + 2 non-affine SISO agents (input augmentation), fixed directed graph, rank-1 design"
agents:
  - name: agent1
    states: [x1, x2, x3]
    f: ["-x1 - x1**5 + x2", "x3", "0"]
    g: ["0", "0", "1"]
    h: "x2"
    x0: [0.5, 1.0, 0.0]
  - name: agent2
    states: [x1, x2, x3]
    f: ["-x1 - x1**3 + x2", "x3", "0"]
    g: ["0", "0", "1"]
    h: "x2"
    x0: [-0.3, -0.8, 0.2]
  - name: agent3
    states: [x1, x2, x3]
    f: ["x1*x2 + x1*x3", "x2**2 + x3", "x1 + x2*x3"]
    g: ["1", "0", "0"]
    h: "x2"
    x0: [0.2, 0.4, -0.1]
  - name: agent4
    states: [x1, x2]
    input: u
    f: ["x2", "-x1 - x2 + u + u**3/3"]
    h: "x1"
    x0: [1.6, -0.5]
    u0: 0.0
  - name: agent5
    states: [x1]
    input: u
    f: ["-x1 + u + sin(u)/2"]
    h: "x1"
    x0: [-1.2]
    u0: 0.2
design:
  b: [2.0, 3.0]        # poles 0, -1, -2; nu = [2, 3, 1]
  mu: 1.0
  q1: 1.0
  r_hat: 1.0
  gain: rank1
topology:
  graphs:
    - name: G
      edges:
        - [agent1, agent2, 0.5]
        - [agent2, agent1, 1.5]
        - [agent3, agent1, 2.0]
        - [agent3, agent2, 1.0]
        - [agent4, agent3, 1.5]
        - [agent4, agent5, 0.5]
        - [agent5, agent2, 1.5]
        - [agent5, agent4, 0.5]
simulation:
  T: 20.0
  h: 0.01
  substeps: 4
  seed: 0
