"""The communication network: directed graphs and the Markov chain that switches between them.

* :mod:`.graphs`: Laplacian, spanning tree (by graph search), balance, union, left null vector; every
  function checks its matrix with :func:`~consensus_core.config.adjacency.validate_adjacency` (re-exported
  here as ``graphs.validate_adjacency``).
* :mod:`.markov`: generator validation, stationary law, the seeded switching path sigma(t) and its
  segments ``[valid_from, valid_until)``.
* :mod:`.impairments`: the impairment layer (drop, delay, jitter per link): which sample of j agent i
  uses at sample k (lockstep, a pure function) and the real-time delivery queue.
"""
