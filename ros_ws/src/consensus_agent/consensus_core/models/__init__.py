"""Agent models and their input-output feedback linearisation (derived once with sympy).

* :mod:`.linearization`: SISO affine agents x' = f(x) + g(x) u, y = h(x) (Section III.A): Lie
  derivatives, relative degree, alpha_i, beta_i, the xi map and internal coordinates eta; the one
  sympy-to-numpy (lambdify) boundary.
* :mod:`.augmentation`: general agents x' = f(x, u) (Section III.B, Thm 3): Definition 2's relative
  degree and the affine augmented agent [x; u] with input w = u'.
* :mod:`.frozen`: the symbolic results without sympy (expressions as text, numeric functions as the
  source lambdify printed), what a stored design holds so that loading it needs no sympy.
"""

from .augmentation import augment, relative_degree_general
from .linearization import LinearizedAgent, lie_derivative, linearize_agent

__all__ = ["LinearizedAgent", "augment", "lie_derivative", "linearize_agent", "relative_degree_general"]
