"""The batched simulator against the single-run simulator, run by run."""

from dataclasses import replace

import numpy as np
import pytest

from can_hil.control import controller as ctl
from can_hil.errors import InputError
from can_hil.model.scenario import load
from can_hil.sim.batch import simulate_batch
from can_hil.sim.metrics import run_summary
from can_hil.sim.simulate import simulate

FLOATS = (
    "rms_accel_mps2",
    "aw_rms_mps2",  # the Wk filter state carried across chunks (chunk=333 below)
    "crest_factor",
    "mtvv_mps2",  # the running window carried across chunks
    "vdv_mps175",
    "mtvv_aw_ratio",
    "vdv_aw_ratio",
    "peak_accel_mps2",
    "max_suspension_deflection_m",
    "max_normalized_tyre_load",
    "max_actuator_force_n",
    "rms_actuator_force_n",
)


def _mixed(n: int, duration: float = 4.0) -> list:
    """Runs with differing roads, speeds, faults (incl. an abrupt failure), delay laws, bounds."""
    rng = np.random.default_rng(11)
    bump, rnd = load("bump"), load("random")
    out = []
    for j in range(n):
        base = bump if j % 3 else rnd
        sc = replace(
            base,
            seed=int(rng.integers(0, 2**31)),
            duration_s=duration,
            delay=str(rng.choice(["uniform", "max", "min"])),
            fault_spec=str(rng.choice(["paper", "none", "steps:1.5=0.1", "0.5"])),
            tau_M_s=float(rng.choice([0.03, 0.05, 0.08])),
        ).with_speed(float(rng.uniform(10, 80)))
        if hasattr(sc.road, "seed"):
            sc = replace(sc, road=replace(sc.road, seed=sc.seed))
        out.append(sc)
    return out


def _check(scs, c, rows):
    for sc, row in zip(scs, rows, strict=True):
        res = simulate(sc, c)
        ref = run_summary(sc, "x", res)
        for k in FLOATS:
            assert row[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-300), (k, sc.describe())
        for k in ("sampled", "transmitted", "deflection_within_zmax"):
            assert row[k] == ref[k], (k, sc.describe())


@pytest.mark.parametrize(
    "name",
    ["paper", "controllers/ft-paper-example.json", "controllers/nft-paper-example.json", "passive"],
)
def test_batch_equals_single_runs(name):
    c = ctl.load(name)
    scs = _mixed(12)
    br = simulate_batch(scs, c, chunk=333)  # a chunk that does not divide the run
    rows = br.summaries()
    _check(scs, c, rows)
    if c is not None:
        # the sample really exercises the trigger and the delay: runs differ in both
        assert len({r["transmitted"] for r in rows}) > 3
        assert {sc.delay for sc in scs} == {"uniform", "max", "min"}
        assert np.all(br.missing_history == 0)


@pytest.mark.parametrize(
    "name", ["paper", "controllers/ft-paper-example.json", "controllers/nft-paper-example.json"]
)
@pytest.mark.parametrize("fault", ["paper", "steps:1.5=0.1"])
def test_shared_fault_profile_equals_single_runs(name, fault):
    """One rho(t) for the whole batch: the one-matrix-per-step path (as sim.simulate)."""
    c = ctl.load(name)
    scs = [replace(sc, fault_spec=fault) for sc in _mixed(10)]
    br = simulate_batch(scs, c, chunk=333)
    rows = br.summaries()
    _check(scs, c, rows)
    assert len({r["transmitted"] for r in rows}) > 3
    assert {sc.delay for sc in scs} == {"uniform", "max", "min"}
    # the default chunk gives the same rows (the chunks only bound memory)
    for a, b in zip(rows, simulate_batch(scs, c).summaries(), strict=True):
        for k in FLOATS:
            assert a[k] == pytest.approx(b[k], rel=1e-12, abs=1e-300), k


def test_eps_zero_and_zero_delay_in_a_batch():
    paper = ctl.load("paper")
    tt = replace(paper, trigger=replace(paper.trigger, eps=0.0))
    scs = [replace(s, tau_m_s=0.0, tau_M_s=0.02) for s in _mixed(4, 2.0)]
    for batch in (scs, [replace(s, fault_spec="paper") for s in scs]):  # mixed / one rho(t)
        rows = simulate_batch(batch, tt).summaries()
        assert all(r["transmitted"] == r["sampled"] == 100 for r in rows)
        _check(batch, tt, rows)


def test_batch_refuses_mixed_steps():
    a = load("bump")
    with pytest.raises(InputError):
        simulate_batch([a, replace(a, step_s=0.002)], None)
    with pytest.raises(InputError):
        simulate_batch([], None)
