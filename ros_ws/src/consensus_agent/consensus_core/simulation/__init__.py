"""Simulation engines and the record they return.

* :mod:`.agent_step`: one agent over one sample (plant, linearising feedback, compensator) and the
  cooperative input: the code the agent node and the centralised reference both run.
* :mod:`.reference`: the centralised sampled-data reference (all agents in one process).
* :mod:`.continuous`: the continuous-time closed loop with tight tolerances (solve_ivp).
* :mod:`.batch`: the sampled-data scheme vectorised over Monte Carlo runs.
* :mod:`.trajectory`: the :class:`~.trajectory.Trajectory` record and its ``.npz`` I/O.

The engines are imported lazily, so ``import consensus_core.simulation.trajectory`` stays light.
"""


def simulate_reference(design, **kwargs):
    """Centralised sampled-data run; see :func:`consensus_core.simulation.reference.simulate_reference`."""
    from .reference import simulate_reference as _simulate_reference

    return _simulate_reference(design, **kwargs)


def simulate_continuous(design, **kwargs):
    """Continuous-time closed loop; see :func:`consensus_core.simulation.continuous.simulate_continuous`."""
    from .continuous import simulate_continuous as _simulate_continuous

    return _simulate_continuous(design, **kwargs)


def simulate_batch(design, **kwargs):
    """Runs vectorised over Monte Carlo paths; see :func:`consensus_core.simulation.batch.simulate_batch`."""
    from .batch import simulate_batch as _simulate_batch

    return _simulate_batch(design, **kwargs)
