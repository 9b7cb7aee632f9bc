"""The sampled certificate over the whole fault range (design/certify/sampled_interval.py): the
schedule is the controller the ECU runs, and a certificate solved at two gains holds at
rho values it never saw."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from can_hil.control.controller import load
from can_hil.design.certify import sampled
from can_hil.design.certify.sampled_interval import certify_interval, schedule
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar

DT = 0.01  # the same automaton with N = 2, dm = 1, dM = 5: seconds, not minutes


def test_the_schedule_is_the_interpolation_the_ecu_runs():
    ctrl = load("comfort")
    sch = schedule(ctrl)
    assert sch is not None
    rhos = np.linspace(*ctrl.rho_bounds, 801)
    for r in rhos[::40]:
        _, _, _, Df = ctrl.at(float(r))  # the ECU's blend (eq. 19)
        np.testing.assert_allclose(r * np.ravel(Df), sch.g(float(r)) * sch.D, rtol=1e-12, atol=0)
    glo, ghi, rlo, rhi = sch.g_range()
    gs = [sch.g(float(r)) for r in rhos]
    assert glo == pytest.approx(min(gs), abs=1e-12) and glo <= min(gs)
    assert ghi >= max(gs) and ghi == pytest.approx(max(gs), rel=1e-5)
    assert ctrl.rho_bounds[0] < rhi < ctrl.rho_bounds[1]  # the parabola's top lies inside
    assert sch.g(rlo) == glo and sch.g(rhi) == ghi


def test_a_controller_whose_vertices_differ_is_not_scheduled():
    ctrl = load("comfort")
    v = list(ctrl.vertices)
    v[0] = dataclasses.replace(v[0], Af=1.01 * v[0].Af)
    bad = dataclasses.replace(ctrl, vertices=tuple(v))
    assert schedule(bad) is None
    with pytest.raises(InputError, match="gain-scheduled"):
        certify_interval(bad, 100.0, dt=DT)
    v = list(ctrl.vertices)
    v[1] = dataclasses.replace(v[1], Df=v[1].Df + 1e-3 * np.abs(v[1].Df).max())
    assert schedule(dataclasses.replace(ctrl, vertices=tuple(v))) is None


@pytest.fixture(scope="module")
def cert():
    """The comfort controller's interval certificate at gamma 100, with the dense re-check
    `can-hil analyze --interval` runs (201 rho): solved once for the module."""
    ctrl = load("comfort")
    return ctrl, certify_interval(ctrl, 100.0, dt=DT, n_dense=201)


def test_the_interval_certificate_holds_at_rho_it_never_saw(cert):
    ctrl, c = cert
    assert c.certified and c.gamma == 100.0
    assert c.max_eig is not None and c.max_eig < 0 and c.min_P is not None and c.min_P > 0
    assert c.dense_worst is not None and c.dense_worst < 0
    sch = schedule(ctrl)
    assert sch is not None
    glo, ghi, _, _ = sch.g_range()
    assert c.g_range[0] == pytest.approx(glo) and c.g_range[1] == pytest.approx(ghi)
    N, dm, dM = 2, 1, 5
    modes, _ = sampled.automaton(N, dm, dM)
    Om = np.asarray(ctrl.trigger.Omega, float)
    Om = Om / np.trace(Om)
    fresh = np.random.default_rng(7).uniform(*ctrl.rho_bounds, 12)
    for r in [*fresh, ctrl.rho_bounds[0], ctrl.rho_bounds[1]]:
        part = c.part_for(float(r), sch)
        trs = sampled.transitions(
            sampled.step_loop(ctrl, QuarterCar(), float(r), DT), N, dm, dM, ctrl.trigger.eps, Om
        )
        worst, minp = sampled.recheck(trs, part.P, part.lam, c.gamma, modes)
        assert worst < 0 and minp > 0, r
        # the same storage function does not certify half the level: the check can fail
        assert sampled.recheck(trs, part.P, part.lam, 0.5 * c.gamma, modes)[0] > 0


def test_a_destabilizing_gain_is_not_certified_over_the_interval():
    ctrl = load("comfort")
    v = [dataclasses.replace(x, Df=60.0 * x.Df) for x in ctrl.vertices]
    c = certify_interval(dataclasses.replace(ctrl, vertices=tuple(v)), 100.0, dt=DT, refine=1)
    assert not c.certified and c.gamma is None and "no certificate" in c.message


def test_bad_gamma_and_retarded_controller_are_refused():
    with pytest.raises(InputError, match="gamma"):
        certify_interval(load("comfort"), -1.0, dt=DT)
    with pytest.raises(InputError):
        certify_interval(load("paper"), 100.0, dt=DT)


def test_cli_interval_needs_gamma_and_reports_the_scope(capsys, monkeypatch, cert):
    """The command asks for exactly the module's certificate (controller, gamma, step,
    dense re-check) and reports it; the SDP itself is the fixture's, not solved again."""
    import json
    import sys

    from can_hil.cli import main

    assert main(["analyze", "comfort", "--method", "sampled", "--interval", "--dt", "0.01"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--gamma" in err[0]
    ctrl, c = cert
    calls = []

    def solved(ctrl_, gamma, **kw):
        calls.append((ctrl_, gamma, kw))
        return c

    monkeypatch.setattr(sys.modules[certify_interval.__module__], "certify_interval", solved)
    rc = main(["analyze", "comfort", "--method", "sampled", "--interval", "--gamma", "100",
               "--dt", "0.01", "--json", "--quiet"])  # fmt: skip
    ((ctrl_, gamma, kw),) = calls
    assert ctrl_.sha256() == ctrl.sha256() and gamma == 100.0
    assert kw["dt"] == DT and kw["n_dense"] == 201 and kw.get("pieces", 1) == 1
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["certified"] and d["scope"].startswith("interval [0.2, 1]")
    assert d["dense_rho"] == 201 and d["dense_worst"] < 0 and d["lmi_max_eig"] < 0
