# Active communication graph, published by the topology manager on <namespace>/topology
# (reliable, transient local: late joiners receive the newest segment).
#
# A segment is a maximal interval of simulation time on which the Markov mode sigma(t) is constant.
# An agent computing sample k uses the segment with valid_from <= t_k < valid_until.

std_msgs/Header header         # stamp = wall time of publication; for segment 0, the run's wall start time
uint64 segment                 # 0, 1, 2, ...: index of this constant-topology segment
uint32 mode                    # Markov state sigma, 0-based index into the experiment's graph set
string graph_name              # name of that graph in the experiment config
uint32 num_agents              # N
float64[] adjacency            # N*N row-major; adjacency[i*N + j] = a_ij > 0 iff agent i receives from j
float64 valid_from             # simulation time [s] from which this graph holds
float64 valid_until            # simulation time [s] until which it holds; +inf when not known yet
uint64 run_id                  # experiment run id (runtime.run_id, chosen by the launcher): receivers ignore other runs
