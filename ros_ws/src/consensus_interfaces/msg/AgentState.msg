# State of one agent at sample k, published once per sample on <namespace>/<agent_name>/state.
#
# Sample k holds the state at simulation time t_k = k*h (plant x, compensator phi, xi_hat) and
# the inputs that were applied over the interval [t_{k-1}, t_k) that led to it (v, u); at k = 0
# v and u are zeros. Lengths are not fixed: xi_hat has sum_l r_l entries (r_l = network relative
# degree of output channel l, p channels; SISO: r), y and v have p, u has m_i, x has n_i, phi has
# sum_l (r_l - r_il). xi_hat is [xi_i^1; phi_i^1; ...; xi_i^p; phi_i^p].
# With design.exchange: observer, agents send each other AgentExchange (theta, v) instead.

std_msgs/Header header         # stamp = simulation time t_k (not wall time); frame_id = agent name
uint32 agent_id                # 0-based index of the agent in the experiment's agent list
uint64 sample                  # k
float64 t                      # t_k [s], full float64 precision (header.stamp rounds to ns)
float64[] xi_hat               # [xi_i; phi_i] at t_k: the quantity neighbours use for v
float64[] y                    # outputs h_i(x_i) at t_k
float64[] v                    # cooperative input held over [t_{k-1}, t_k)
float64[] u                    # plant input at t_k^- (end of [t_{k-1}, t_k), with v held)
float64[] x                    # plant state x_i at t_k
float64[] phi                  # local compensator state phi_i at t_k (empty when r_i = r)
float64[] theta                # theta_i = C xi_hat_i at t_k (design.exchange: observer; empty otherwise)
uint32 topology_segment        # Topology.segment that was active over [t_{k-1}, t_k)
uint32[] neighbor_ids          # in-neighbours j (a_ij > 0) whose xi_hat entered v
float64[] neighbor_age         # real-time mode: age [s, wall] of the xi_hat used from each; lockstep: 0
uint64 run_id                  # experiment run id (runtime.run_id, chosen by the launcher): receivers ignore other runs
