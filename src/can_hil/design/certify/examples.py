"""Small test controllers of the certificate (for tests and the solver benchmark, not
designs): a rho-independent skyhook-like DOFC and its re-assignment to other rho bounds.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from can_hil.control.controller import Controller, Network, Trigger, Vertex, load


def example_skyhook(c: float = 1500.0, a: float = 2.0, name: str = "skyhook-test") -> Controller:
    """A simple, well-conditioned rho-independent DOFC (for tests, not a design):
    xt1' = -a xt1 + zs'' (leaky integral of the body acceleration ~ body velocity),
    u = -c xt1 (N, c in N s/m); xt2..xt4 are stable filters of the outputs that do
    not act (Df = 0).  Af = diag(-a, -5, -10, -20) 1/s, Bf = 0."""
    Af = np.diag([-a, -5.0, -10.0, -20.0])
    Bf = np.zeros((4, 4))
    Cf = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    Df = np.array([[-c, 0.0, 0.0, 0.0]])
    paper = load("paper")
    assert paper is not None
    verts = tuple(Vertex(r, Af.copy(), Bf.copy(), Cf.copy(), Df.copy()) for r in (1.0, 0.2))
    return Controller(
        name=name,
        vertices=verts,
        rho_bounds=(0.2, 1.0),
        trigger=Trigger(0.5, paper.trigger.Omega.copy()),
        network=Network(0.02, 0.01, 0.05),
    )


def with_rho_bounds(ctrl: Controller, lo: float, hi: float = 1.0) -> Controller:
    """The same vertex matrices, re-assigned to the vertices rho = hi (vertex 1) and lo."""
    v1, v2 = ctrl.vertices[0], ctrl.vertices[-1]
    return replace(ctrl, rho_bounds=(lo, hi), vertices=(replace(v1, rho=hi), replace(v2, rho=lo)))
