# The paper's numerical example (Section V.B): the same five agents under a randomly switching topology.
#
# Choices the paper leaves open (documented in the README):
# * Graphs: G1 = {agent2 <- agent1, agent3 <- agent2}, G2 = {agent4 <- agent3, agent5 <- agent4, agent1 <- agent5},
#   unit weights. Neither is balanced nor has a spanning tree; their union is the directed ring
#   agent1 -> agent2 -> ... -> agent5 -> agent1, which is balanced and has a spanning tree (assumption A4).
# * Markov chain: the paper's Q = [[-1, 1], [1, -1]], pi = [1/2, 1/2]; initial mode G1; seed 1.
# * Initial states: as in paper_fixed.yaml.
name: paper_switching
description: "Nguyen, Sec. V.B: 5 heterogeneous SISO affine agents, Markov switching between two directed graphs"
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
  b: [2.0, 3.0]
  mu: 1.0
  q1: 1.0
  r_hat: 1.0
  gain: rank1
topology:
  graphs:
    - name: G1
      edges:
        - [agent2, agent1, 1.0]
        - [agent3, agent2, 1.0]
    - name: G2
      edges:
        - [agent4, agent3, 1.0]
        - [agent5, agent4, 1.0]
        - [agent1, agent5, 1.0]
  generator: [[-1.0, 1.0], [1.0, -1.0]]
  initial_mode: 0
simulation:
  T: 30.0
  h: 0.01
  substeps: 4
  seed: 1
