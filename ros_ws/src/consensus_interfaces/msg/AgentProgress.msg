# How far one agent is in a lockstep run, published sparsely on <namespace>/<agent_name>/progress: when its
# sample k is a multiple of the progress stride S = max(1, lockstep_window // 2), at the run's last sample,
# and when it starts waiting for a topology segment it does not hold (once per k). It means "this agent has
# published its AgentState of sample k". Read by its in-neighbours that do not read its state anyway
# (lockstep flow control: no agent subscribes to an out-neighbour's state for flow control any more) and
# by the topology manager (which releases a segment once the slowest agent reaches its start). Real-time
# runs publish none.

std_msgs/Header header         # stamp = simulation time t_k of the sample (not wall time); frame_id = agent name
uint32 agent_id                # 0-based index of the agent in the experiment's agent list
uint64 sample                  # k: the newest sample this agent has published
uint64 run_id                  # experiment run id (runtime.run_id, chosen by the launcher): receivers ignore other runs
