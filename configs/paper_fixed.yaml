# The paper's numerical example (Section V.A): five heterogeneous SISO affine agents, fixed directed graph.
#
# Choices the paper leaves open (its figures are missing from the source), documented in the README:
# * Graph: a directed graph with a spanning tree (roots agent1 and agent2, which listen to each other)
#   whose Laplacian eigenvalues are {0, 1.5, 2, 2.5, 3}, so Re lambda_min(L) = 1.5, as the text's speed
#   figure "1.5 sqrt(q1)" implies. Not balanced. Edges (receiver <- sender, weight):
#   agent1 <- agent2 (0.5); agent2 <- agent1 (1.5); agent3 <- agent1 (2), agent2 (1);
#   agent4 <- agent3 (1.5), agent5 (0.5); agent5 <- agent2 (1.5), agent4 (0.5).
#   The left null vector of L is w = [0.75, 0.25, 0, 0, 0]: the agreement value is set by agents 1 and 2.
# * Initial states: ours (the paper gives none); outputs y_i(0) = x_{i,2}(0) spread over [-1.2, 1.6].
name: paper_fixed
description: "Nguyen, Sec. V.A: 5 heterogeneous SISO affine agents, fixed directed graph, rank-1 design"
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
    states: [x1, x2, x3]
    f: ["-4*x1 - x1**3 + x2", "x3", "0"]
    g: ["0", "0", "1"]
    h: "x2"
    x0: [0.0, 1.6, -0.5]
  - name: agent5
    states: [x1, x2, x3]
    f: ["-2*x1 - x1**5 + x2", "x3", "0"]
    g: ["0", "0", "1"]
    h: "x2"
    x0: [0.4, -1.2, 0.3]
design:
  b: [2.0, 3.0]        # s^3 + 3 s^2 + 2 s = s (s + 1)(s + 2): poles 0, -1, -2; nu = [2, 3, 1]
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
