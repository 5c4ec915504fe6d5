"""ROS-free design library for distributed output consensus (never imports rclpy)."""


# ---- simulation engines (facade; imported lazily so `import consensus_core` stays light) --------
def simulate_reference(design, **kwargs):
    """Centralised sampled-data run; see :func:`consensus_core.reference.simulate_reference`."""
    from .reference import simulate_reference as _simulate_reference

    return _simulate_reference(design, **kwargs)


def simulate_continuous(design, **kwargs):
    """Continuous-time closed loop (solve_ivp); see :func:`consensus_core.continuous.simulate_continuous`."""
    from .continuous import simulate_continuous as _simulate_continuous

    return _simulate_continuous(design, **kwargs)


def simulate_batch(design, **kwargs):
    """Sampled-data runs vectorised over Monte Carlo runs; see :func:`consensus_core.vectorized.simulate_batch`."""
    from .vectorized import simulate_batch as _simulate_batch

    return _simulate_batch(design, **kwargs)
