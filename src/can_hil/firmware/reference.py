"""The host test's reference: a deterministic input script and the Python model's answer.

``dofc_reference.h`` holds it; ``test_main.c`` runs the C step on the same
inputs and checks the force against it within ``realize.tolerance``.

The text is the same on every machine.  The model is the realization's
discretization (computed without BLAS, exact.py) run by :class:`FsumRuntime`,
DofcRuntime with every sum of products correctly rounded (``math.fsum``) and
the vertex blend elementwise: IEEE float64 products and correctly rounded sums
give the same bits everywhere, where BLAS kernels (numpy's ``@``,
``tensordot``) differ in the last bits between processors.  The tolerance is
printed rounded down to :data:`TOL_DIGITS` significant digits: it comes from
float64 linear algebra (the float32 rounding error, the slowest mode), whose
last-bit noise (~1e-12 relative) cannot reach a third digit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from can_hil.control.runtime import DofcRuntime
from can_hil.firmware.ctext import fill, flit, header_comment
from can_hil.firmware.realize import Realization, tolerance

#: steps of the host test's reference trajectory
REFERENCE_STEPS = 5000
#: the reference force is stored every REFERENCE_EVERY steps (the C test steps them all)
REFERENCE_EVERY = 2
#: significant digits of the printed tolerance REF_TOL_N (rounded down: still a bound)
TOL_DIGITS = 3


class FsumRuntime(DofcRuntime):
    """DofcRuntime with the same float64 trajectory on every machine.

    The blend is w0 K0 + w1 K1 elementwise and each matrix-vector product a
    ``math.fsum`` of elementwise products: every operation is an IEEE
    correctly rounded one, in a fixed order.
    """

    def _law(self, rho: float) -> tuple[np.ndarray, np.ndarray]:
        w = self.dd.controller.weights(rho)
        K = self.dd.K[0] * w[0]
        Df = self.dd.Df[0] * w[0]
        for j in range(1, w.size):
            K = K + self.dd.K[j] * w[j]
            Df = Df + self.dd.Df[j] * w[j]
        return K, Df

    @staticmethod
    def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray | float:
        if M.ndim == 1:
            return math.fsum((M * v).tolist())
        return np.array([math.fsum(row) for row in (M * v).tolist()])


def round_down(x: float, digits: int = TOL_DIGITS) -> float:
    """x > 0 rounded down to `digits` significant decimal digits."""
    e = math.floor(math.log10(x)) - digits + 1
    return math.floor(x / 10.0**e) * 10.0**e


def reference(real: Realization) -> dict[str, Any]:
    """A deterministic input script and the float64 DofcRuntime's answer.

    Samples of a synthetic y with ~2/3 released, delays stepping through
    [tau_m, tau_M], rho sweeping beyond both bounds, a safe-state episode and a
    stale packet (older than the ring) that exercises the missing-history rule.
    Inputs are float32 values so both sides see the same numbers.
    """
    dd = real.dd
    sps = real.sps
    dt = real.dt
    net = real.controller.network
    lo = math.ceil(net.tau_m / dt - 1e-9)
    hi = max(lo, math.floor(net.tau_M / dt + 1e-9))
    n = REFERENCE_STEPS
    f32 = np.float32
    # measured rho, held per sample (one value per h), sweeping beyond both bounds
    rho_s = np.array(
        [f32(0.6 + 0.55 * math.sin(2 * math.pi * i * sps / 2500.0)) for i in range(-(-n // sps))],
        dtype=np.float32,
    )
    rho = np.repeat(rho_s, sps)[:n]
    arrivals: dict[int, tuple[int, float, float]] = {}
    last = -1
    for i in range(n // sps):
        if i % 3 == 2:
            continue
        d = lo + (7 * i) % (hi - lo + 1)
        a = max(i * sps + d, last)
        last = a
        y0 = f32(3.0 * math.sin(0.7 * i) + 0.5 * math.cos(2.3 * i))
        y1 = f32(0.02 * math.sin(0.31 * i))
        arrivals[a] = (i, float(y0), float(y1))
    stale_step = 4 * n // 5
    arrivals[stale_step] = (max(stale_step // sps - real.history - 3, 0), 0.5, -0.001)
    safe_on, safe_off = n // 2, n // 2 + 7 * sps + 3
    rt = FsumRuntime(dd, history=real.history)
    u = np.empty(n)
    events = []
    for k in range(n):
        if k == safe_on:
            rt.enter_safe()
        if k == safe_off:
            rt.exit_safe()
        if k in arrivals:
            seq, v0, v1 = arrivals[k]
            rt.on_sample(seq, np.array([v0, v1]))
            events.append((k, seq, v0, v1))
        u[k] = rt.step(float(rho[k]))
    return {
        "rho": rho_s,
        "u": u,
        "events": events,
        "safe_on": safe_on,
        "safe_off": safe_off,
        "missing_history": rt.missing_history,
        "tol": round_down(tolerance(real) * float(np.max(np.abs(u)))),
    }


def reference_h(real: Realization) -> str:
    ref = reference(real)
    ev = ",\n".join(
        f"    {{{k}u, {seq}u, {flit(y0)}, {flit(y1)}}}" for k, seq, y0, y1 in ref["events"]
    )

    def rows(a: np.ndarray, fmt: Any = flit) -> str:
        return ",\n".join(
            "    " + ", ".join(fmt(x) for x in a[i : i + 6]) for i in range(0, a.size, 6)
        )

    def g8(x: float) -> str:  # 8 significant digits: 5e-9 relative, far below the tolerance
        t = f"{float(x):.8g}"
        return t + ("f" if ("." in t or "e" in t) else ".0f")

    n_rho = ref["rho"].size
    u_kept = ref["u"][::REFERENCE_EVERY]

    what = "dofc_reference.h: Python DofcRuntime reference for test_main.c."
    return fill(
        "dofc_reference.h",
        header=header_comment(real, what),
        steps=REFERENCE_STEPS,
        every=REFERENCE_EVERY,
        safe_on=ref["safe_on"],
        safe_off=ref["safe_off"],
        missing_history=ref["missing_history"],
        tol_n=f"{ref['tol']:.{TOL_DIGITS}g}f",
        events=ev,
        n_rho=n_rho,
        rho_rows=rows(ref["rho"]),
        n_u=u_kept.size,
        u_rows=rows(u_kept, g8),
    )
