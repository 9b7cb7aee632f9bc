"""The sampled certificate (design/certify/sampled.py): its model is the simulator's loop, its
claims are re-checked and hold on simulated runs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from can_hil.control.controller import load
from can_hil.design.certify import sampled
from can_hil.errors import InputError
from can_hil.model.plant import QuarterCar, discretize_plant
from can_hil.model.scenario import load as load_scenario
from can_hil.sim.simulate import simulate

RHO = 0.624


def _run(dt: float, rho: float = RHO, ctrl_name: str = "comfort"):
    ctrl = load(ctrl_name)
    sc = dataclasses.replace(load_scenario("bump"), fault_spec=f"{rho}", step_s=dt)
    return ctrl, sc, simulate(sc, ctrl)


def _path(ctrl, sc, res, dt):
    """theta along the run from the step matrices and the run's own releases and arrivals;
    the held slot (virtual arrivals for slots not released) and slot values per step."""
    L = sampled.step_loop(ctrl, sc.plant, float(res.rho[0]), dt)
    dp = discretize_plant(sc.plant, dt)
    t, _, w = sc.exogenous(dt)
    n = res.rho.size
    N = round(ctrl.network.h / dt)
    dm = round(ctrl.network.tau_m / dt)
    released = {
        int(i): round(a / dt) for i, a in zip(res.release_seq, res.arrival_time, strict=True)
    }
    nslots = (n - 1) // N + 1
    arrival, rel, prev = [], [], -1
    for j in range(nslots):
        a = released.get(j)
        rel.append(a is not None)
        a = max(prev, j * N + dm) if a is None else a
        arrival.append(a)
        prev = a
    nt = L.Ad.shape[0]
    th = np.zeros((n + 1, nt))
    v = np.zeros((nslots, 2))
    held = np.full(n, -1)
    j = -1
    for s in range(n):
        if s % N == 0:
            k = s // N
            y = L.Xi @ th[s]
            v[k] = y if (rel[k] or k == 0) else v[k - 1]
        while j + 1 < nslots and arrival[j + 1] <= s:
            j += 1
        held[s] = j
        yt = v[j] if j >= 0 else np.zeros(2)
        road = dp.Gw0 * w[s] + dp.Gw1 * w[s + 1]
        th[s + 1] = L.Ad @ th[s] + L.Bv @ yt
        th[s + 1, :4] += road
    return L, th, v, held, rel, N, dm


def test_automaton_modes_and_transitions():
    modes, trans = sampled.automaton(20, 10, 50)
    assert len(modes) == 60
    ms = set(modes)
    for p, d in modes:  # the held slot has arrived, its successor is not yet due
        assert d * 20 + p >= 10 and (d - 1) * 20 + p < 50
    for a, b in trans:
        assert a in ms and b in ms
    # from the last phase the offset grows by one before arrivals; elsewhere it never grows
    assert all(b[1] <= a[1] + (1 if b[0] == 0 else 0) for a, b in trans)
    with pytest.raises(InputError):
        sampled.automaton(20, 0, 50)


def test_step_matrices_reproduce_the_simulator():
    dt = 0.001
    ctrl, sc, res = _run(dt)
    _, th, *_ = _path(ctrl, sc, res, dt)
    x = res.x
    scale = np.abs(x).max(axis=0)
    assert np.abs(th[: x.shape[0], :4] - x).max(axis=0).max() / scale.max() < 1e-9
    assert res.release_seq.size < res.sampled  # an event-triggered run: both branches occur


def test_every_step_of_a_run_is_a_transition_with_its_trigger_condition():
    dt = 0.001
    ctrl, sc, res = _run(dt)
    L, th, v, held, rel, N, dm = _path(ctrl, sc, res, dt)
    dM = round(ctrl.network.tau_M / dt)
    _, trans = sampled.automaton(N, dm, dM)
    tset = set(trans)
    Om = np.asarray(ctrl.trigger.Omega)
    eps = ctrl.trigger.eps
    n = held.size
    start = 3 * N  # from rest: the first slots are not in flight yet
    checked = {"hold": 0, "release": 0, "keep": 0}
    for s in range(start, n - 1):
        k, k1 = s // N, (s + 1) // N
        a = (s % N, k - held[s])
        b = ((s + 1) % N, k1 - held[s + 1])
        assert (a, b) in tset, (s, a, b)
        if b[0] == 0:
            y = L.Xi @ th[s + 1]
            last = v[k]
            q = eps**2 * last @ Om @ last - (last - y) @ Om @ (last - y)
            if rel[k1]:
                assert q < 0 or np.allclose(q, 0, atol=1e-18)
                checked["release"] += 1
            else:
                assert q >= 0
                checked["keep"] += 1
        else:
            checked["hold"] += 1
    assert min(checked.values()) > 0


@pytest.fixture(scope="module")
def coarse_cert():
    """The certificate of the built-in comfort controller at a coarse 5 ms step (the same
    automaton, 12 modes: seconds instead of minutes)."""
    ctrl = load("comfort")
    return ctrl, sampled.certify_rho(ctrl, QuarterCar(), RHO, dt=0.005)


def test_coarse_certificate_holds_and_bounds_a_simulated_run(coarse_cert):
    ctrl, c = coarse_cert
    assert c.certified and c.gamma is not None
    assert c.max_eig is not None and c.max_eig < 0 and c.min_P is not None and c.min_P > 0
    dt = 0.005
    _, sc, res = _run(dt)
    _, _, w = sc.exogenous(dt)
    z2 = (res.accel**2 + res.deflection**2).sum()
    ratio = float(np.sqrt(z2 / (w[:-1] ** 2).sum()))
    assert 0 < ratio < c.gamma


def test_a_certificate_with_a_worse_gamma_fails_the_recheck(coarse_cert):
    ctrl, c = coarse_cert
    L = sampled.step_loop(ctrl, QuarterCar(), RHO, 0.005)
    trs = sampled.transitions(
        L, 4, 2, 10, ctrl.trigger.eps, np.asarray(ctrl.trigger.Omega) / np.trace(ctrl.trigger.Omega)
    )
    modes, _ = sampled.automaton(4, 2, 10)
    worst, _ = sampled.recheck(trs, c.P, c.lam, c.gamma, modes)
    assert worst < 0
    worst_low, _ = sampled.recheck(trs, c.P, c.lam, 0.5 * c.gamma, modes)
    assert worst_low > 0


def test_destabilizing_controller_is_not_certified():
    ctrl = load("comfort")
    v = [dataclasses.replace(x, Df=60.0 * x.Df) for x in ctrl.vertices]
    bad = dataclasses.replace(ctrl, vertices=tuple(v))
    c = sampled.certify_rho(bad, QuarterCar(), RHO, dt=0.005)
    assert not c.certified and c.gamma is None


def test_retarded_controller_is_refused_with_one_line():
    with pytest.raises(InputError, match="Bf = 0"):
        sampled.step_loop(load("paper"), QuarterCar(), 0.6, 0.001)


def test_a_piece_with_an_affine_storage_function_is_certified_inside():
    ctrl = load("comfort")
    plant = QuarterCar()
    # a 10 ms step: the same automaton with N = 2, dm = 1, dM = 5 (seconds, not minutes)
    res = sampled.certify_common(ctrl, plant, [0.2, 0.25, 0.3], dt=0.01, gamma=100.0, affine=True)
    assert all(c.certified for c in res)
    assert all(c.gamma == pytest.approx(100.0, rel=1e-12) for c in res)
    # the storage function differs along rho (affine, not one matrix)
    m = next(iter(res[0].P))
    assert not np.allclose(res[0].P[m], res[2].P[m])
    worst, rho = sampled.dense_check(ctrl, plant, res, [0.21, 0.235, 0.27, 0.29], 0.375, 0.01)
    assert worst < 0 and 0.2 < rho < 0.3


def test_cli_refuses_a_retarded_controller_in_one_line(capsys):
    from can_hil.cli import main

    assert main(["analyze", "paper", "--method", "sampled"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) <= 2 and "Bf = 0" in err[-1]


def test_recheck_of_an_indefinite_solver_point_says_no_instead_of_raising():
    """A solver point with a negative diagonal in P (an infeasible margin problem) made the
    relative eigenvalue NaN and numpy raised LinAlgError: now it is 'not positive'."""
    P = np.array([[1.0, 0.0], [0.0, -2.0]])
    assert sampled.rel_min_eig(P) == -np.inf
    assert sampled.rel_min_eig(np.eye(2)) == pytest.approx(1.0)
    assert sampled.rel_max_eig(np.full((2, 2), np.nan), np.ones(2)) == np.inf
    assert sampled.rel_max_eig(-np.eye(2), np.ones(2)) == pytest.approx(-1.0)
