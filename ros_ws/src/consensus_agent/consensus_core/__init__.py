"""ROS-free design library for distributed output consensus (never imports rclpy).

The sub-packages follow the data's path:

* :mod:`.config`: experiment files (records, loading and validation, expressions, overrides);
* :mod:`.models`: agent models and their feedback linearisation;
* :mod:`.design`: closed loop, compensators, gains, the network's design with assumptions checked;
* :mod:`.network`: directed graphs and the Markov switching chain;
* :mod:`.theory`: the predictions (speeds, eigenvalues, agreement, exact second moments);
* :mod:`.simulation`: the per-agent step, the engines (reference, continuous, batch), Trajectory;
* :mod:`.wire`: the wire contract of the distributed runtime (topics, QoS, message encoding);
* :mod:`.bag`: rosbag2 recording and reading (rosbags);
* :mod:`.analysis`: metrics, run reports against the predictions, figures;
* :mod:`.errors`: the named errors; :mod:`.jsonio`: the one JSON serialiser.

The engines are also reachable from here (imported lazily, so ``import consensus_core`` stays light).
"""

from .simulation import simulate_batch, simulate_continuous, simulate_reference

__all__ = ["simulate_batch", "simulate_continuous", "simulate_reference"]
