"""What the theory says about a design beyond the predictions it carries, computed without simulating the plants.

The predictions every design carries (closed-loop eigenvalues, consensus speed, agreement value, Thm 4's
stated rate) are :mod:`consensus_core.design.predictions`; this package holds the heavier analyses.

* :mod:`.moments`: exact second moments of the Markov-jump linearised network (the mean-square rate).
* :mod:`.linear_network`: exact responses of the zero-order-hold discretised linearised network.
* :mod:`.delay`: the linearised network with delayed neighbour data: its exact rate and break point.
"""
