"""Theorems 1 and 2 (can_hil.lmi) and the design/analyze CLI.

One synthesis on the paper's example is shared by the module (two
convex-concave rounds keep it to ~15 s on 2 cores).
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from can_hil.control.controller import Vertex, from_dict
from can_hil.design import closed_loop, hinf
from can_hil.design.certify import theorem1
from can_hil.design.solver import sdp
from can_hil.design.synthesis import synthesize
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar


@pytest.fixture(scope="module")
def design() -> synthesize.DesignResult:
    return synthesize.synthesize(max_iter=2)


def test_synthesis_on_the_paper_example_is_verified(design: synthesize.DesignResult) -> None:
    d = design
    # round 1 is Theorem 2 exactly as printed; the paper reports gamma_min = 75.69
    assert 75.0 < d.gamma_theorem2_min < 77.0
    assert d.gamma <= d.gamma_theorem2
    # (a) Theorem 1 re-certifies the recovered controller at the claimed gamma
    assert d.analysis.certified and d.gamma_certified <= d.gamma * (1 + 1e-4)
    # (b) every LMI holds at the returned values, and the congruence derivation
    # (eqs. 39-43) maps the Theorem-2 point onto a valid Theorem-1 certificate
    assert d.worst_margin > 0
    assert max(d.implied_theorem1_max_eig) < 0
    # (c) delay-free loop stable at and between the vertices
    assert set(d.stability) == {"0.2", "0.4", "0.6", "0.8", "1"}
    assert all(v < 0 for v in d.stability.values())
    # Remark 5: eps >= eps0
    assert d.eps >= 0.5 - 1e-9
    c = d.controller
    assert len(c.vertices) == 2 and {v.rho for v in c.vertices} == {0.2, 1.0}
    for v in c.vertices:
        for m in (v.Af, v.Bf, v.Cf, v.Df):
            assert np.all(np.isfinite(m))
    # the file format round-trips
    c2 = from_dict(json.loads(json.dumps(c.to_dict())), "roundtrip")
    assert c2.gamma == pytest.approx(d.gamma)
    assert np.allclose(c2.vertices[1].Af, c.vertices[1].Af)
    assert c2.extra["design"]["gamma_certified"] == pytest.approx(d.gamma_certified)


def test_analysis_rejects_a_destabilizing_controller(design: synthesize.DesignResult) -> None:
    c = design.controller
    flipped = replace(
        c,
        name="flipped",
        vertices=tuple(replace(v, Df=-20 * v.Df) for v in c.vertices),
    )
    res = theorem1.analyze(flipped)
    assert not res.certified
    assert res.gamma is None
    assert res.status == "infeasible"
    assert not all(res.stable.values())


def test_analysis_certifies_the_design_with_a_given_claim(design: synthesize.DesignResult) -> None:
    res = theorem1.analyze(design.controller, gamma_claim=design.gamma)
    assert res.certified and res.status == "optimal"
    assert res.gamma <= design.gamma * (1 + 1e-6)
    assert max(res.lmi_max_eig["Phi"]) < 0 and res.worst_margin > 0
    assert set(res.eigs) == {"0.2", "0.6", "1"}


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"tau_m": 0.05, "tau_M": 0.01}, "tau_M must be >= tau_m"),
        ({"rho_bounds": (1.0, 0.2)}, "rho bounds inverted"),
        ({"eps_min": 0.0}, "eps_min"),
        ({"eps_min": -1.0}, "eps_min"),
        ({"h": 0.0}, "sampling period h must be > 0"),
        ({"h": -0.02}, "sampling period h must be > 0"),
        ({"solver": "MOSEK"}, "unknown solver"),
    ],
)
def test_bad_input_is_refused(kw: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        synthesize.synthesize(**kw)


@pytest.mark.parametrize("eps0", [0.99, 5.0])
def test_huge_eps_min_reports_the_trigger_as_infeasible(eps0: float) -> None:
    with pytest.raises(sdp.DesignError) as ei:
        synthesize.synthesize(eps_min=float(eps0), fault_tolerant=False, max_iter=1)
    e = ei.value
    assert e.status == "infeasible" and e.constraint_set == "trigger"
    assert "eps_min" in str(e)


def test_absurd_delay_reports_infeasibility() -> None:
    with pytest.raises(sdp.DesignError) as ei:
        synthesize.synthesize(tau_M=5.0, fault_tolerant=False, time_triggered=True, max_iter=1)
    e = ei.value
    assert e.status == "infeasible" and e.constraint_set == "delay"
    assert "tau_M" in str(e)


def test_hinf_references_are_consistent(design: synthesize.DesignResult) -> None:
    ref = hinf.hinf_references(controllers={"ft": design.controller})
    lb = ref["lower_bound"]["gamma"]
    passive = ref["passive"]["hinf"]
    ft = ref["controllers"]["ft"]
    assert ref["lower_bound"]["status"] == "optimal"
    assert 0 < lb < passive
    assert ft["delay_free"]["stable"] and lb <= ft["delay_free"]["hinf"]
    for entry in ft["delayed"].values():
        # admissible constant delays: never above a Theorem-1 certified gamma
        assert entry["stable"] and entry["hinf"] <= design.gamma_certified * (1 + 1e-6)


def test_closed_loop_matches_eq_15() -> None:
    """A hand-built controller: A0, A1 of eq. 15 and the delay-free eigenvalues."""
    from can_hil.control.controller import Controller, Network, Trigger

    Af = -np.diag([1.0, 2.0, 3.0, 4.0])
    Bf = 0.1 * np.eye(4)
    Cf = np.arange(8.0).reshape(4, 2) / 10
    Df = np.array([[1.0, -2.0, 3.0, -4.0]])
    c = Controller(
        "t", (Vertex(1.0, Af, Bf, Cf, Df),), (0.2, 1.0), Trigger(0.5, np.eye(2)),
        Network(0.02, 0.01, 0.05),
    )  # fmt: skip
    p = QuarterCar()
    cl = closed_loop.closed_loop(c, p, 0.6)
    from can_hil.model.plant import state_space

    A, B, B1, C1, D1 = state_space(p)
    assert np.allclose(cl.A0[:4, 4:], 0.6 * B @ Df)
    assert np.allclose(cl.A1[4:, :4], Cf @ C1)
    assert np.allclose(cl.A1[4:, 4:], Bf + 0.6 * Cf @ D1 @ Df)
    assert np.allclose(cl.Xi, np.hstack([C1, 0.6 * D1 @ Df]))


def test_cli_analyze_and_bad_input(design: synthesize.DesignResult, tmp_path, capsys) -> None:
    import argparse

    from can_hil.commands.analyze import add_subparser as add_analyze_parser
    from can_hil.commands.design import add_subparser as add_design_parser

    ap = argparse.ArgumentParser(prog="can-hil")
    sub = ap.add_subparsers(dest="command", required=True)
    add_design_parser(sub)
    add_analyze_parser(sub)
    path = tmp_path / "ft.json"
    design.controller.save(path)
    a = ap.parse_args(["analyze", str(path), "--method", "theorem1", "--json", "--quiet"])
    rc = a.func(a)
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["certified"] is True
    for k in ("status", "gamma", "eps", "solve_time_s", "certified"):
        assert k in out
    for argv, match in [
        (["design", "--tau-min", "0.05", "--tau-max", "0.01"], "tau-max"),
        (["design", "--rho-min", "1", "--rho-max", "0.2"], "rho bounds inverted"),
        (["design", "--eps-min", "0"], "eps-min"),
        (["design", "--h", "0"], "--h"),
    ]:
        a = ap.parse_args(argv)
        with pytest.raises(InputError, match=match):
            a.func(a)


def test_shared_output_design_is_certified_between_the_vertices() -> None:
    """Beyond the paper: shared Cf, Df make the vertex LMIs cover every rho."""
    d = synthesize.synthesize(shared_output=True, max_iter=1)
    v1, v2 = d.controller.vertices
    assert np.allclose(v1.Df, v2.Df) and np.allclose(v1.Cf, v2.Cf)
    assert not np.allclose(v1.Af, v2.Af)
    assert d.analysis.certified
    assert d.analysis.rho_points == [0.2, 0.4, 0.6, 0.8, 1.0]
    assert d.settings["shared_output"] is True
