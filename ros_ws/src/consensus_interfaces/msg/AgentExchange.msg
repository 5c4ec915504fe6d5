# What an agent sends its out-neighbours with design.exchange: observer (the Remark after Thm 1), once per
# sample on <namespace>/<agent_name>/exchange: theta_i = C xi_hat_i at t_k and the cooperative input v_i it
# held over [t_{k-1}, t_k) (zeros at k = 0). Receivers rebuild xi_hat_i with a Luenberger observer. The full
# AgentState is still published on <agent_name>/state for monitors and recorders; no agent subscribes to it.

std_msgs/Header header         # stamp = simulation time t_k (not wall time); frame_id = agent name
uint32 agent_id                # 0-based index of the agent in the experiment's agent list
uint64 sample                  # k
float64 t                      # t_k [s], full float64 precision
float64[] theta                # theta_i = C xi_hat_i at t_k (c entries, c = rows of C)
float64[] v                    # cooperative input held over [t_{k-1}, t_k) (p entries)
uint64 run_id                  # experiment run id (runtime.run_id, chosen by the launcher): receivers ignore other runs
