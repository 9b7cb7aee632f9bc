"""Command output shared by `can-hil design` and `can-hil analyze`: the error line, the
trigger matrix Omega with its units, and the human-readable lines of each certificate."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from can_hil.design.settings import GAMMA_UNIT

OMEGA_UNITS = (("s^4/m^2", "s^2/m^2"), ("s^2/m^2", "1/m^2"))  # y = [m/s^2, m]


def err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def fmt_omega(Om: np.ndarray | None, eps: float = 1.0) -> str:
    if Om is None:
        return "n/a (time-triggered)" if eps == 0 else "n/a"
    return (
        f"[[{Om[0, 0]:.6g} {OMEGA_UNITS[0][0]}, {Om[0, 1]:.3g} {OMEGA_UNITS[0][1]}], "
        f"[{Om[1, 0]:.3g} {OMEGA_UNITS[1][0]}, {Om[1, 1]:.6g} {OMEGA_UNITS[1][1]}]]"
    )


def describe_certificate(r: Any) -> list[str]:
    """Human-readable lines of a `design.certify.certificate.CertResult`."""
    from can_hil.design.certify.certificate import SCOPE_VERTICES

    gam = "none" if r.gamma is None else f"{r.gamma:.4f} {GAMMA_UNIT}"
    if not r.stable:
        verdict = "REFUSED (destabilizing): " + r.message
    elif not r.certified:
        verdict = r.message or "not certified"
    elif r.scope == SCOPE_VERTICES:
        verdict = "at the vertices only: NO guarantee between them"
    else:
        rng = r.rho_range or (r.rho_checked[0], r.rho_checked[-1])
        verdict = f"over the whole rho range [{rng[0]:g}, {rng[1]:g}]" + (
            f" (the LMIs at rho {', '.join(f'{x:.6g}' for x in r.rho_checked)})"
        )
    t = r.timing
    lb = r.lower_bounds or {}
    kind = "Wirtinger + reciprocally convex" if r.method == "wirtinger" else "Jensen, as the paper"
    lines = [
        f"method:            {r.method} (Theorem 1, {kind})",
        f"certified:         {'yes' if r.certified else 'no'}, scope: "
        + (r.scope if r.certified else "not certified"),
        f"verdict:           {verdict}",
        f"gamma certified:   {gam}",
        f"eps:               {r.eps:.6g} (1); Omega (scale free): "
        + ("n/a" if r.Omega is None else str(np.round(np.asarray(r.Omega), 6).tolist())),
        f"rho solved:        {[round(x, 6) for x in r.rho_checked]}; dense re-check at "
        f"{r.rho_dense} rho: worst max eig "
        + ("n/a" if r.lmi_max_eig is None else f"{r.lmi_max_eig:.3e}")
        + ("" if r.dense_worst_rho is None else f" at rho = {r.dense_worst_rho:.4g}")
        + " (internal units, must be < 0)",
        "lower bounds:      "
        + (
            ", ".join(f"{k} {v:.4f}" for k, v in lb.items() if isinstance(v, float))
            + f" {GAMMA_UNIT} (H-inf norm w -> z, constant delays)"
            if lb
            else "n/a"
        ),
        "timing:            "
        + ", ".join(f"{k.removesuffix('_s')} {v:.2f} s" for k, v in t.items())
        + f"; {r.n_solves} solves, {r.solver_iterations} iterations",
    ]
    return lines


def describe_interval(r: Any) -> list[str]:
    """Human-readable lines of a `design.certify.sampled_interval.IntervalCert`."""
    gam = "none" if r.gamma is None else f"{r.gamma:.4f} {GAMMA_UNIT}"
    pieces = "; ".join(
        f"g [{p['g_range'][0]:.4f}, {p['g_range'][1]:.4f}] max eig {p['lmi_max_eig']:.2e}"
        for p in r.pieces
    )
    dense = (
        "n/a"
        if r.dense_worst is None
        else f"{r.dense_rho} rho on the simulator's blended step, worst max eig "
        f"{r.dense_worst:.3e} (relative, must be < 0)"
    )
    return [
        f"method:            sampled, interval (the loop at step {r.dt * 1e3:g} ms: {r.modes} "
        f"modes, {r.transitions} transitions, {r.lifted} of them with the S-procedure in the "
        "gain)",
        f"certified:         {'yes' if r.certified else 'no'}, scope: {r.scope}",
        f"verdict:           {r.message or 'certified'}",
        f"gamma certified:   {gam} (sum z'z dt <= gamma^2 sum w'w dt from rest, "
        "road rate held over each step)",
        f"eps:               {r.eps:.6g} (1)",
        f"gain g = rho s(rho): [{r.g_range[0]:.4f}, {r.g_range[1]:.4f}] over rho "
        f"{list(r.rho_bounds)} (extremes at rho {r.g_rho[0]:.4g}, {r.g_rho[1]:.4g})",
        f"pieces:            {pieces or 'n/a'}",
        "proof re-check:    worst max eig "
        + ("n/a" if r.max_eig is None else f"{r.max_eig:.3e}")
        + " (the LMIs at the two gains of each piece, numpy, SI; must be < 0)",
        f"dense check:       {dense}",
        f"time:              {r.time_s:.1f} s",
    ]


def describe_sampled(r: Any) -> list[str]:
    """Human-readable lines of a `design.certify.sampled.SampledCert`."""
    gam = "none" if r.gamma is None else f"{r.gamma:.4f} {GAMMA_UNIT}"
    rows = ", ".join(
        f"{c.rho:.4g} (" + (f"max eig {c.max_eig:.2e}" if c.max_eig is not None else c.status) + ")"
        for c in r.per_rho
    )
    dense = (
        "n/a"
        if r.dense_worst is None
        else f"{r.dense_rho} rho, worst max eig {r.dense_worst:.3e} at rho = "
        f"{r.dense_worst_rho:.4g} (relative, must be < 0)"
    )
    return [
        f"method:            sampled (the loop at step {r.dt * 1e3:g} ms: {r.modes} modes, "
        f"{r.transitions} transitions per rho, trigger branches released / kept)",
        f"certified:         {'yes' if r.certified else 'no'}, scope: {r.scope}",
        f"verdict:           {r.message or 'certified'}",
        f"gamma certified:   {gam} (sum z'z dt <= gamma^2 sum w'w dt from rest, "
        "road rate held over each step)",
        f"eps:               {r.eps:.6g} (1)",
        f"rho solved:        {rows}",
        f"dense check:       {dense}",
        f"time:              {r.time_s:.1f} s",
    ]
