# The observer variant (the Remark after Thm 1) on the paper's example (Section V.A): the same five
# agents, graph, initial states and rank-1 design as paper_fixed.yaml, but agents exchange only
# theta_i = C xi_hat_i (here C = [1, 0, 0]: theta_i = y_i) and their cooperative input v_i. Every agent runs
# a Luenberger observer of itself and of each in-neighbour (poles -6, -9, -12 [1/s], faster than the
# consensus speed 1), and v_i uses the estimates. The agreement value is the one of paper_fixed.yaml
# (sum_i w_i nu^T xi_hat_i is still conserved).
name: paper_observer
description: "Nguyen, Sec. V.A agents and graph, observer variant (Remark after Thm 1): only theta_i = y_i and v_i on the wire"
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
  exchange: observer   # neighbours send theta = C xi_hat and v, not xi_hat
  observer:
    C: [1, 0, 0]       # theta_i = y_i
    poles: [-6, -9, -12]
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
