"""Agent models and their input-output feedback linearisation (derived once with sympy).

* :mod:`.linearization`: SISO affine agents x' = f(x) + g(x) u, y = h(x) (Section III.A): Lie
  derivatives, relative degree, alpha_i, beta_i, the xi map and internal coordinates eta; the one
  sympy-to-numpy (lambdify) boundary.
"""

from .linearization import LinearizedAgent, lie_derivative, linearize_agent

__all__ = ["LinearizedAgent", "lie_derivative", "linearize_agent"]
