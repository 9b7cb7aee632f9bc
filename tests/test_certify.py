"""design/certify/certificate.py (+ wirtinger, lmiform, lmisolve, examples): the Theorem 1
certificate, Jensen and Wirtinger, over the rho range (docs/comfort.md)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

import certify_helpers
from can_hil.control import controller
from can_hil.control.schedule import schedule
from can_hil.design.certify import certificate, certproblem, examples, wirtinger
from can_hil.design.certify.theorem1 import theorem1_matrix
from can_hil.design.closed_loop import ClosedLoop, closed_loop
from can_hil.design.hinf import closed_loop_hinf
from can_hil.design.solver import lmiform, lmisolve
from can_hil.model.plant import QuarterCar

# one namespace over the modules of the certificate (private helpers included)
C: Any = SimpleNamespace(
    **{
        **vars(lmiform),
        **vars(wirtinger),
        **vars(certproblem),
        **vars(certificate),
        **vars(examples),
        **vars(certify_helpers),
    }
)
ROOT = Path(__file__).resolve().parents[1]

PAPER = controller.load("paper")
# rho-independent, well conditioned; a common certificate exists on [0.9, 1] (not on [0.6, 1],
# confirmed by theorem1.analyze)
AFFINE = C.with_rho_bounds(C.example_skyhook(1500.0), 0.9)
# a non-affine variant: Df scheduled (rho Df(rho) is quadratic in rho)
NONAFF = replace(
    AFFINE,
    name="skyhook-scheduled",
    vertices=(AFFINE.vertices[0], replace(AFFINE.vertices[1], Df=AFFINE.vertices[0].Df / 0.9)),
)


@pytest.fixture(scope="module")
def affine_jensen() -> certificate.CertResult:
    return C.certify(AFFINE, method="jensen")


def test_jensen_block_matches_theorem1() -> None:
    rng = np.random.default_rng(0)
    X = C._variables("jensen", 8, True, False, False)
    v = X.values(rng.standard_normal(X.n))
    cl = closed_loop(PAPER, QuarterCar(), 0.6)
    vv = dict(v, Om=v["Om"] * np.eye(2), eps2=0.25, g=v["g"])
    M1 = theorem1_matrix(cl, vv, 0.01, 0.07, True, numeric=True)
    M2 = C.theta_lmi(
        C.loop_at(PAPER, QuarterCar(), 0.6), 0.01, 0.01, 0.07, 0.25, True, "jensen"
    ).evaluate(v)
    assert np.abs((M1 + M1.T) / 2 - M2).max() <= 1e-12 * np.abs(M2).max()


def test_svec_map_and_structured_schur_are_exact() -> None:
    """The linear map handed to the solvers equals the direct evaluation, and the
    structured Schur matrix of lmisolve equals the brute-force one."""
    rng = np.random.default_rng(1)
    L = C.loop_at(PAPER, QuarterCar(), 0.6)
    X = C._variables("wirtinger", 8, True, False, False)
    x = rng.standard_normal(X.n)
    lm = C.theta_lmi(L, 0.03, 0.01, 0.07, 0.25, True, "wirtinger")
    F, f = C._lmi_map(lm, X)
    Mv = lm.evaluate(X.values(x))
    assert np.abs(F @ x + f - C.svec(Mv)).max() <= 1e-12 * np.abs(Mv).max()
    blocks = [lm] + [b for b in C.positivity_lmis("wirtinger", 8, True) if b.sense == "rcc"]
    g = [lmisolve._Group([b], X) for b in blocks]
    maps = {
        k: (np.eye(1) if v.kind == "scalar" else lmisolve._basis_map(v)) for k, v in X.v.items()
    }
    acc: dict = {}
    Xs, Zs = [], []
    for gr in g:
        A = rng.standard_normal((1, gr.N, gr.N))
        B = rng.standard_normal((1, gr.N, gr.N))
        Xs.append(A @ A.transpose(0, 2, 1) + np.eye(gr.N))
        Zs.append(B @ B.transpose(0, 2, 1) + np.eye(gr.N))
        gr.schur(Xs[-1], Zs[-1], acc)
    m = X.n
    M = np.zeros((m, m))
    for (v1, v2), Gk in acc.items():
        a, b = X.v[v1], X.v[v2]
        M[a.off : a.off + a.size, b.off : b.off + b.size] += maps[v1] @ Gk @ maps[v2].T
    idx = rng.choice(m, 25, replace=False)
    for i in idx:
        ei = np.zeros(m)
        ei[i] = 1
        Ai = [gr.lop(ei, X) for gr in g]
        for j in idx:
            ej = np.zeros(m)
            ej[j] = 1
            Aj = [gr.lop(ej, X) for gr in g]
            ref = sum(
                np.einsum("nij,nji->", a, x_ @ b @ z)
                for a, b, x_, z in zip(Ai, Aj, Xs, Zs, strict=True)
            )
            assert M[i, j] == pytest.approx(ref, rel=1e-9, abs=1e-9 * np.abs(M).max())


def test_affine_controller_is_exact_on_the_interval(affine_jensen: certificate.CertResult) -> None:
    r = affine_jensen
    assert r.affine and r.certified and r.interval_certified
    assert r.scope == C.SCOPE_AFFINE
    assert r.rho_checked == [0.9, 1.0]
    # convexity: the dense re-check can only confirm it
    assert r.lmi_max_eig < 0


def test_sdp_solution_recheck(affine_jensen: certificate.CertResult) -> None:
    """Every LMI block negative (positive) with a margin at the returned values, and gamma
    above the independent H-infinity lower bounds."""
    r = affine_jensen
    assert r.lmi_max_eig_grid < 0 and r.worst_margin > 0
    assert all(v > 0 for k, v in r.pos_min_eig.items() if not k.startswith("["))
    assert r.gamma >= r.lower_bounds["const_delay"]
    assert r.gamma >= r.lower_bounds["delay_free"]
    # an independent re-evaluation: rebuild the LMIs at rho = 0.95 with the returned values
    c = C._Certifier(
        AFFINE, QuarterCar(), 0.02, 0.01, 0.05, AFFINE.trigger.eps, None, "jensen", None, 1.0
    )
    c.precond(r.lower_bounds["const_delay"])
    pr = c.problem([0.95])
    g = (r.gamma * c.pc.sw) ** 2
    M = C.theta_lmi(pr.loops[0], pr.tau_m, pr.tau_m, pr.eta_M, pr.eps2, True, "jensen", g)
    assert np.linalg.eigvalsh(M.evaluate(r.values)).max() < 0


def test_unit_invariance(affine_jensen: certificate.CertResult) -> None:
    """Time in 0.1 s units and lengths in mm: same gamma (1 %) and verdict."""
    c2, p2, net, perf = C.rescale_units(AFFINE, QuarterCar(), 0.1, 1e-3)
    r2 = C.certify(c2, plant=p2, method="jensen", perf=perf, **net)
    assert r2.certified == affine_jensen.certified and r2.scope == affine_jensen.scope
    assert r2.gamma == pytest.approx(affine_jensen.gamma, rel=0.01)
    # and the lower bounds agree (they are computed in the model's units)
    assert r2.lower_bounds["const_delay"] == pytest.approx(
        affine_jensen.lower_bounds["const_delay"], rel=1e-3
    )


def test_destabilizing_controller_is_refused() -> None:
    bad = replace(
        PAPER, name="flipped", vertices=tuple(replace(v, Df=-20 * v.Df) for v in PAPER.vertices)
    )
    r = C.certify(bad, method="jensen")
    assert not r.certified and r.gamma is None and r.scope == C.SCOPE_NONE
    assert "unstable at rho" in r.message


def test_paper_controller_vertices_only() -> None:
    """eq. 51: certified at its vertices (59.47, Jensen), but no common certificate on a grid."""
    r = C.certify(PAPER, method="jensen", rho_grid=3, refine=0)
    assert not r.affine
    assert r.certified and not r.interval_certified
    assert r.scope == C.SCOPE_VERTICES
    assert "NO guarantee between them" in r.message
    assert 59.0 < r.gamma < 60.0
    assert r.lmi_max_eig > 0  # the vertex certificate does fail between the vertices


def test_wirtinger_not_worse_than_jensen(affine_jensen: certificate.CertResult) -> None:
    r = C.certify(AFFINE, method="wirtinger")
    assert r.certified and r.scope == C.SCOPE_AFFINE
    assert r.gamma <= affine_jensen.gamma * (1 + 2e-3)


def test_vectorized_hinf_matches_design_hinf() -> None:
    L = C.loop_at(PAPER, QuarterCar(), 0.6)
    cl = ClosedLoop(0.6, L.A0, L.A1, L.A2, L.A3, L.Cz, L.Xi)
    for tau in (None, 0.01, 0.07):
        assert C.hinf_norm(L, tau) == pytest.approx(closed_loop_hinf(cl, tau)["hinf"], rel=1e-6)


def test_a_gain_scheduled_controller_is_exact_at_its_extreme_gains() -> None:
    """NONAFF's Df is scheduled: rho Df(rho) = g(rho) D, the loop affine in g, so the LMIs at
    the two rho where g is extreme are a proof for the interval; the dense re-check agrees."""
    r = C.certify(NONAFF, method="jensen", rho_grid=5)
    assert not r.affine
    assert r.certified and r.interval_certified, r.message
    assert r.scope == C.SCOPE_SCHEDULED and len(r.rho_checked) == 2
    assert r.lmi_max_eig < 0 and r.rho_dense >= 200
    # not the same as the vertex problem: g is largest inside the range, not at rho_max
    _, _, ra, rb = schedule(NONAFF).g_range()
    assert sorted(r.rho_checked) == pytest.approx(sorted([ra, rb]))


def test_common_certificate_on_a_grid_for_a_controller_scheduled_in_more_than_df() -> None:
    ns = replace(
        NONAFF,
        name="skyhook-cf",
        vertices=(NONAFF.vertices[0], replace(NONAFF.vertices[1], Cf=1.05 * NONAFF.vertices[1].Cf)),
    )
    assert schedule(ns) is None
    r = C.certify(ns, method="jensen", rho_grid=5)
    assert not r.affine
    assert r.certified and r.interval_certified, r.message
    assert r.scope.startswith("interval (common certificate, grid ")
    assert r.lmi_max_eig < 0 and r.rho_dense >= 200


def test_lk_chain_along_a_simulated_trajectory(affine_jensen: certificate.CertResult) -> None:
    """Numerical check of the Wirtinger derivation (docs/comfort.md) on a simulated
    closed-loop trajectory with a time-varying delay and arbitrary e, w:
      (i)  dV/dt (finite differences of V computed by exact quadrature of the path)
           = 2 eta_a' P Pi2 xi + V2' + thd'(tau_m^2 R1 + d^2 R2) thd - I1 - I2,
      (ii) I1 >= Wirtinger bound, I2 >= Wirtinger + reciprocally convex bound,
      (iii) xi' Theta(eta) xi = (i) with I1, I2 replaced by their bounds + z'z - g w'w + trigger."""
    rng = np.random.default_rng(3)
    r = affine_jensen  # only for realistic values of the data scale (the same certify call)
    c = C._Certifier(AFFINE, QuarterCar(), 0.02, 0.01, 0.05, 0.5, None, "wirtinger", None, 1.0)
    c.precond(r.lower_bounds["const_delay"])
    pr = c.problem([0.95])
    L = pr.loops[0]
    n = 8

    # random admissible variables (P, R > 0, [[R~, X], [X', R~]] >= 0)
    def spd(k):
        A = rng.standard_normal((k, k))
        return A @ A.T / k + 0.1 * np.eye(k)

    v = {
        "P": spd(3 * n),
        "Q1": spd(n),
        "Q2": spd(n),
        "R1": spd(n),
        "R2": spd(n),
        "Om": 0.7,
        "g": 2.0,
    }
    R2t = np.kron(np.diag([1.0, 3.0]), v["R2"])
    from scipy.linalg import sqrtm

    Rh = np.real(sqrtm(R2t))
    v["X"] = (
        0.9 * Rh @ np.linalg.qr(rng.standard_normal((2 * n, 2 * n)))[0] @ Rh
    )  # ||R~^-1/2 X R~^-1/2|| = 0.9
    big = np.block([[R2t, v["X"]], [v["X"].T, R2t]])
    assert np.linalg.eigvalsh(big).min() > 0
    tau_m, eta_M = pr.tau_m, pr.eta_M
    S = 2800  # steps per internal time unit (eta_M = 1)
    dt = eta_M / S
    im, iM = round(tau_m / dt), S
    K, H = 3 * S, S
    th = np.zeros((H + K + 1, n))
    th[: H + 1] = rng.standard_normal(n)  # constant history
    thd = np.zeros((H + K + 1, n))
    etak = np.array(
        [im + ((k * 7) % (iM - im)) for k in range(K + 1)]
    )  # sawtooth-like delay (steps)
    tt = np.arange(K + 1) * dt
    w = 0.3 * np.sin(3 * tt) + 0.2 * np.cos(11 * tt)
    e = np.stack([0.2 * np.sin(5 * tt + 1), 0.1 * np.cos(7 * tt)], 1)
    for k in range(K):
        i = H + k
        thd[i] = L.A0 @ th[i] + L.A1 @ th[i - etak[k]] + L.A2 @ e[k] + L.A3[:, 0] * w[k]
        th[i + 1] = th[i] + dt * thd[i]
    d = eta_M - tau_m

    def integ(a, b):  # int of theta over grid indices [a, b] (exact for the piecewise-linear path)
        return dt * (th[a:b].sum(0) + th[a + 1 : b + 1].sum(0)) / 2 if b > a else np.zeros(n)

    def quad(M, a, b):  # int theta' M theta over [a, b]
        x0, x1 = th[a:b], th[a + 1 : b + 1]
        return (
            dt
            * float(
                np.einsum("ki,ij,kj->", x0, M, x0)
                + np.einsum("ki,ij,kj->", x0, M, x1)
                + np.einsum("ki,ij,kj->", x1, M, x1)
            )
            / 3
        )

    def V(i):
        ea = np.concatenate([th[i], integ(i - im, i), integ(i - iM, i - im)])
        v1 = ea @ v["P"] @ ea
        v2 = quad(v["Q1"], i - im, i) + quad(v["Q2"], i - iM, i - im)
        f1 = np.einsum("ki,ij,kj->k", thd[i - im : i], v["R1"], thd[i - im : i])
        f2 = np.einsum("ki,ij,kj->k", thd[i - iM : i], v["R2"], thd[i - iM : i])
        u = (np.arange(im) + 0.5) * dt  # u - (t - tau_m) at interval midpoints
        v3 = tau_m * dt * float(f1 @ u)
        u2 = np.clip(
            (np.arange(iM) + 0.5) * dt, 0, d
        )  # measure of s in [-eta_M, -tau_m] with t + s <= u
        v3 += d * dt * float(f2 @ u2)
        return v1 + v2 + v3

    errs, slack1, slack2, alg = [], [], [], []
    for k in range(H // 2, K - 1, 97):
        i = H + k
        ek = etak[k]
        nu1 = integ(i - im, i) / tau_m
        nu2 = integ(i - ek, i - im) / ((ek - im) * dt) if ek > im else th[i - im]
        nu3 = integ(i - iM, i - ek) / ((iM - ek) * dt) if ek < iM else th[i - iM]
        xi = np.concatenate(
            [th[i], th[i - ek], th[i - im], th[i - iM], nu1, nu2, nu3, e[k], [w[k]]]
        )
        lm = C.theta_lmi(L, ek * dt, tau_m, eta_M, 0.25, True, "wirtinger")
        Th = lm.evaluate(v)
        # (i) derivative identity; the slope on (k, k+1) is the average: central value
        dV = (V(i + 1) - V(i)) / dt
        ea = np.concatenate([th[i], tau_m * nu1, integ(i - iM, i - im)])
        ead = np.concatenate([thd[i], th[i] - th[i - im], th[i - im] - th[i - iM]])
        I1 = tau_m * dt * float(np.einsum("ki,ij,kj->", thd[i - im : i], v["R1"], thd[i - im : i]))
        I2 = (
            d
            * dt
            * float(np.einsum("ki,ij,kj->", thd[i - iM : i - im], v["R2"], thd[i - iM : i - im]))
        )
        Vd = (
            2 * ea @ v["P"] @ ead
            + th[i] @ v["Q1"] @ th[i]
            - th[i - im] @ (v["Q1"] - v["Q2"]) @ th[i - im]
            - th[i - iM] @ v["Q2"] @ th[i - iM]
            + thd[i] @ (tau_m**2 * v["R1"] + d**2 * v["R2"]) @ thd[i]
            - I1
            - I2
        )
        errs.append(abs(dV - Vd) / (abs(I1) + abs(I2) + abs(2 * ea @ v["P"] @ ead) + 1e-300))
        # (ii) bounds
        W1 = (th[i] - th[i - im]) @ v["R1"] @ (th[i] - th[i - im])
        O0 = th[i] + th[i - im] - 2 * nu1
        W1 += 3 * O0 @ v["R1"] @ O0
        z1 = np.concatenate([th[i - im] - th[i - ek], th[i - im] + th[i - ek] - 2 * nu2])
        z2 = np.concatenate([th[i - ek] - th[i - iM], th[i - ek] + th[i - iM] - 2 * nu3])
        zz = np.concatenate([z1, z2])
        W2 = zz @ big @ zz
        slack1.append((I1 - W1) / max(I1, 1e-300))
        slack2.append((I2 - W2) / max(I2, 1e-300))
        # (iii) algebra of Theta
        z = L.Cz @ th[i]
        yt = L.Xi @ th[i - ek] + e[k]
        rest = z @ z - v["g"] * w[k] ** 2 + v["Om"] * (0.25 * yt @ yt - e[k] @ e[k])
        alg.append(
            abs(xi @ Th @ xi - (Vd + I1 + I2 - W1 - W2 + rest))
            / (abs(xi @ Th @ xi) + abs(I2) + 1e-300)
        )
    assert max(errs) < 1e-2, max(errs)  # discretization O(dt)
    assert min(slack1) > -1e-9 and min(slack2) > -1e-9
    assert max(alg) < 1e-9, max(alg)


def test_ft_example_interval_with_wirtinger_only() -> None:
    """ft-paper-example: Jensen certifies the vertices only; Wirtinger finds one common
    certificate on a rho grid that passes the dense re-check (docs/comfort.md)."""
    ft = controller.load(ROOT / "controllers" / "ft-paper-example.json")
    rw = C.certify(ft, method="wirtinger", rho_grid=5)
    assert rw.certified and rw.interval_certified and rw.scope == C.scope_grid(5, rw.rho_dense)
    assert rw.rho_dense == 201
    assert rw.lmi_max_eig < 0
    assert rw.gamma >= rw.lower_bounds["const_delay"]
