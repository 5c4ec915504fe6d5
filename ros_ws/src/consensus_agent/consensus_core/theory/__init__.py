"""What the theory predicts, computed from a design without simulating the plants.

* :mod:`.predictions`: closed-loop eigenvalues, consensus speed (Thm 2, eq. 13), the agreement value,
  Thm 4's stated mean-square rate, and :func:`~.predictions.predict` that assembles a design's
  predictions.
* :mod:`.moments`: exact second moments of the Markov-jump linearised network (the mean-square rate).
* :mod:`.linear_network`: exact responses of the zero-order-hold discretised linearised network.
"""
