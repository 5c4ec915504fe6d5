"""SISO agents in the general form x' = f(x, u), y = h(x) (Section III.B, Thm 3): input augmentation.

The input becomes a state and its derivative the new input: x_tilde = [x; u], x_tilde' = f_tilde +
g_tilde w with f_tilde = [f(x, u); 0], g_tilde = [0; 1], w = u' (eq. siso-nonlin-augmented). The
augmented agent is affine, so it is linearised like any affine agent
(:func:`consensus_core.models.linearization.linearize_agent`); its relative degree is r_i + 1, with
r_i the relative degree of Definition 2: d/du L_f^k h = 0 for k < r_i and != 0 at k = r_i, where
L_f differentiates along f(x, u) with u held constant. Its linearising feedback
w = (u_tilde - alpha_tilde) / beta_tilde with beta_tilde = d/du L_f^{r_i} h and alpha_tilde =
L_f_tilde^{r_i + 1} h is the cascade controller of eq. (consensus-ctlr-siso-gen): the compensator
produces w, an integrator turns it into the plant input u.

In a network, affine and general agents mix: the network relative degree r is the maximum over the
affine r_i and the augmented r_i + 1, and every agent, augmented or not, gets the same target closed
loop (one pole at 0) from its compensator.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config.specs import AgentSpec
from ..errors import LinearizationError
from ..lazy import lazy_module
from .linearization import lie_derivative

sp = lazy_module("sympy")  # imported when a design is derived, not when a stored one is loaded

__all__ = ["relative_degree_general", "augment"]


def relative_degree_general(spec: AgentSpec) -> int:
    """r_i of Definition 2 for x' = f(x, u), y = h(x) (checked symbolically).

    Raises
    ------
    LinearizationError
        ``spec`` is affine, or d/du L_f^k h is identically zero for every k = 0..n (the input never
        reaches the output).
    """
    if spec.affine:
        raise LinearizationError(spec.name, "relative_degree_general is for agents in the general form x' = f(x, u)")
    u = spec.input_symbol
    f = sp.Matrix(spec.f)
    phi = sp.expand(spec.h)
    for k in range(spec.n + 1):
        if sp.simplify(sp.diff(phi, u)) != 0:
            return k
        phi = lie_derivative(phi, f, spec.symbols)
    raise LinearizationError(
        spec.name,
        f"relative degree (Definition 2) undefined: d/d{spec.input_name} L_f^k h is identically zero for every "
        f"k = 0..{spec.n} (n = {spec.n}); the input {spec.input_name} never reaches the output h = {spec.h}")


def augment(spec: AgentSpec) -> AgentSpec:
    """The affine augmented agent of a general one: states [x; u], f_tilde = [f(x, u); 0],
    g_tilde = [0; ...; 0; 1], x_tilde(0) = [x(0); u(0)], same output h(x).

    The relative degree of Definition 2 is checked first (:func:`relative_degree_general`), so an
    input that never reaches the output is reported in the terms of the general form.
    """
    relative_degree_general(spec)
    u = spec.input_symbol
    n = spec.n
    return dataclasses.replace(
        spec,
        states=(*spec.states, spec.input_name),
        symbols=(*spec.symbols, u),
        f=(*spec.f, sp.Integer(0)),
        g=tuple(sp.Integer(0) for _ in range(n)) + (sp.Integer(1),),
        x0=np.concatenate([np.asarray(spec.x0, dtype=float), [float(spec.u0)]]),
    )
