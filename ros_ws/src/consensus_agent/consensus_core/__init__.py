"""ROS-free design library for distributed output consensus (never imports rclpy).

The sub-packages in their import order (each imports only from those before it; tests/test_layers.py):

* :mod:`.errors`: the named errors; :mod:`.jsonio`: the one JSON serialiser; :mod:`.lazy`;
* :mod:`.config`: experiment files (records, loading and validation, the adjacency check, expressions,
  overrides);
* :mod:`.network`: directed graphs and the Markov switching chain, the impairment layer;
* :mod:`.models`: agent models and their feedback linearisation;
* :mod:`.design`: closed loop, compensators, gains, the network's design with assumptions checked and
  its predictions (speeds, eigenvalues, agreement);
* :mod:`.theory`: exact second moments, delayed neighbour data, exact linear responses;
* :mod:`.simulation`: the per-agent step, the engines (reference, continuous, batch), Trajectory;
* :mod:`.wire`, :mod:`.cdr`, :mod:`.progress`, :mod:`.diagnostics`, :mod:`.periods`, :mod:`.resume`:
  the distributed runtime's contract (topics, QoS, message encoding, flow control, reports, restarts);
* :mod:`.runtime`: the agent's runtime decisions (the lockstep scheduler, the real-time tick clock and
  stale-data policy, the topology segments received);
* :mod:`.bag`: rosbag2 recording and reading (rosbags);
* :mod:`.analysis`: metrics, run reports against the predictions, figures.

The engines are also reachable from here (imported lazily, so ``import consensus_core`` stays light).
"""

from .simulation import simulate_batch, simulate_continuous, simulate_reference

__all__ = ["simulate_batch", "simulate_continuous", "simulate_reference"]
