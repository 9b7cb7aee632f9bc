"""The actuator-side controller at a fixed step, and the one factory that picks its backend.

`ControllerRuntime` is the interface the actuator ECU and the step-by-step
simulator drive: on_sample() when a packet is delivered, step() once per
controller step, enter_safe()/exit_safe() around a safe-state episode.  Two
implementations: `DofcRuntime` (numpy, float64) and the generated C step
behind ctypes (can_hil.firmware.runtime.CDofcRuntime); the factory that
builds either is can_hil.firmware.runtime.make_runtime.

DofcRuntime.step is one compiled call (can_hil.jit): the vertex blend and the
matrix-vector product of the step on scalars.  The numpy formulation it
replaces, kept as step_blend() (DiscreteDofc.blend, np.concatenate, two
products), made ~10 small-array calls per step, four times every millisecond
on the full car; the kernel does the same operations on scalars, with the two
vertices' gains packed in one array at construction and xt advanced in place:
55 us per step in numpy, 3.3 us compiled (benchmarks/bench_nodes.py, 2-core
2 GHz EPYC at a load average of 13, CPU time).  tests/test_vehicle_kernel.py
checks the two agree to rounding.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from can_hil.control.dofc import DiscreteDofc
from can_hil.control.history import DEFAULT_HISTORY, SampleHistory
from can_hil.jit import njit


@runtime_checkable
class ControllerRuntime(Protocol):
    """What the actuator ECU and the step-by-step simulator need of a controller."""

    @property
    def dd(self) -> DiscreteDofc: ...
    @property
    def nc(self) -> int: ...
    @property
    def sps(self) -> int: ...
    @property
    def k(self) -> int: ...
    @property
    def safe(self) -> bool: ...
    @property
    def missing_history(self) -> int: ...
    @property
    def xt(self) -> np.ndarray: ...

    def reset(self) -> None: ...
    def on_sample(self, seq: int, y: np.ndarray) -> None: ...
    def step(self, rho: float) -> float: ...
    def enter_safe(self) -> None: ...
    def exit_safe(self) -> None: ...


@njit
def _dofc_step(KD, w0, w1, xt, xd, yt):  # pragma: no cover - compiled
    """u of DofcRuntime.step_blend, and xt advanced in place.  KD (2, nc + 1, 2 nc + ny):
    rows :nc the vertices' K, row nc their Df; K(w) = w0 K[0] + w1 K[1], Df(w) likewise,
    u = Df(w) xt, xt <- K(w) [xt; xd; yt]."""
    nc = xt.shape[0]
    u = 0.0
    for i in range(nc):
        u += (w0 * KD[0, nc, i] + w1 * KD[1, nc, i]) * xt[i]
    nxt = np.empty(nc)
    for i in range(nc):
        a = 0.0
        for m in range(nc):
            a += (w0 * KD[0, i, m] + w1 * KD[1, i, m]) * xt[m]
        for m in range(nc):
            a += (w0 * KD[0, i, nc + m] + w1 * KD[1, i, nc + m]) * xd[m]
        for m in range(yt.shape[0]):
            a += (w0 * KD[0, i, 2 * nc + m] + w1 * KD[1, i, 2 * nc + m]) * yt[m]
        nxt[i] = a
    for i in range(nc):
        xt[i] = nxt[i]
    return u


class DofcRuntime:
    """The numpy controller at a fixed step: event-driven ZOH, history, DOFC.

    The actuator ECU calls on_sample() when a packet is delivered and step()
    once per controller step; the offline simulator uses the same pieces
    (DiscreteDofc.blend, SampleHistory) in a batched loop and is tested against
    this class.  Before the first packet ytilde = 0 and the delayed state is 0
    (x0 = 0).  step() advances the array xt in place (copy it to keep a state).
    """

    def __init__(self, dd: DiscreteDofc, history: int = DEFAULT_HISTORY) -> None:
        self.dd = dd
        self.nc = dd.controller.nc
        self.sps = dd.steps_per_sample
        self.hist = SampleHistory(self.nc, dd.K.shape[2] - 2 * self.nc, self.sps, history)
        # the compiled step's data, once: both vertices (one vertex: padded with a zero
        # vertex of weight 0), and Controller.weights on floats (eq. 49: clip, a1)
        ctrl = dd.controller
        nv = dd.K.shape[0]
        cls = type(self)  # a subclass with its own arithmetic keeps it (step_blend)
        self._compiled = (
            nv in (1, 2) and cls._law is DofcRuntime._law and cls._matvec is DofcRuntime._matvec
        )
        pad = 2 - nv if self._compiled else 0
        K = np.concatenate([dd.K, np.zeros((pad,) + dd.K.shape[1:])])
        D = np.concatenate([dd.Df, np.zeros((pad,) + dd.Df.shape[1:])])
        self._KD = np.zeros((K.shape[0], self.nc + 1, K.shape[2]))
        self._KD[:, : self.nc] = K
        self._KD[:, self.nc, : self.nc] = D
        self._lo, self._hi = (float(r) for r in ctrl.rho_bounds)
        self._first_is_max = nv == 2 and ctrl.vertices[0].rho >= ctrl.vertices[1].rho
        self._nv = nv
        self.reset()
        if self._compiled:  # load (or compile) the kernel now, not in a real-time loop's step
            _dofc_step(self._KD, 1.0, 0.0, self.xt.copy(), self.hist._zero, self.hist.yt)

    def reset(self) -> None:
        self.k = 0
        self.xt = np.zeros(self.nc)
        self.hist.reset()
        self.safe = False

    @property
    def yt(self) -> np.ndarray:
        return self.hist.yt

    @property
    def i_k(self) -> int | None:
        return self.hist.i_k

    @property
    def missing_history(self) -> int:
        return self.hist.missing

    @property
    def start_sample(self) -> int:
        return self.hist.start_sample

    def enter_safe(self) -> None:
        """Safe state: command zero force (a passive suspension) until exit_safe()."""
        self.safe = True

    def exit_safe(self) -> None:
        """Leave the safe state with a fresh controller: zero state, empty history and ZOH.

        The clock k keeps running, so sequence numbers keep mapping to steps."""
        k = self.k
        self.reset()
        self.k = k
        self.hist.restart(k)  # xt was zero before the restart

    def on_sample(self, seq: int, y: np.ndarray) -> None:
        """Deliver packet (seq, y(seq h)) at the current step (the ZOH releases it at once)."""
        self.hist.deliver(seq, y, self.k)

    def weights(self, rho: float) -> tuple[float, float]:
        """Controller.weights(rho) of a one- or two-vertex DOFC as two floats (the
        padded vertex of a one-vertex DOFC weighs 0)."""
        if self._nv == 1:
            return 1.0, 0.0
        r = min(max(float(rho), self._lo), self._hi)
        a1 = (r - self._lo) / (self._hi - self._lo)
        return (a1, 1.0 - a1) if self._first_is_max else (1.0 - a1, a1)

    def step(self, rho: float) -> float:
        """Advance one step with the measured rho; returns u[k] (N) for [k dt, (k+1) dt)."""
        if not self._compiled:
            return self.step_blend(rho)
        k, hist = self.k, self.hist
        if k % self.sps == 0:  # a sampling instant: remember xt(i h)
            hist.record(k // self.sps, self.xt)
        self.k = k + 1
        if self.safe:
            return 0.0
        if self._nv == 1:
            w0, w1 = 1.0, 0.0
        else:  # self.weights(rho), inline: this runs four times a millisecond
            lo, hi = self._lo, self._hi
            a1 = (min(max(float(rho), lo), hi) - lo) / (hi - lo)
            w0, w1 = (a1, 1.0 - a1) if self._first_is_max else (1.0 - a1, a1)
        return _dofc_step(self._KD, w0, w1, self.xt, hist.delayed(k), hist.yt)

    def step_blend(self, rho: float) -> float:
        """step() in numpy (_law: DiscreteDofc.blend, then the products _matvec): the
        reference of the compiled step, and the path of a DOFC with more than two
        vertices or of a subclass that defines its own _law or _matvec."""
        if self.k % self.sps == 0:  # a sampling instant: remember xt(i h)
            self.hist.record(self.k // self.sps, self.xt)
        if self.safe:
            self.k += 1
            return 0.0
        K, Df = self._law(rho)
        u = float(self._matvec(Df, self.xt))
        v = np.concatenate([self.xt, self.hist.delayed(self.k), self.hist.yt])
        self.xt = np.asarray(self._matvec(K, v), dtype=float)
        self.k += 1
        return u

    def _law(self, rho: float) -> tuple[np.ndarray, np.ndarray]:
        """(K, Df) of the step at the measured rho (eq. 49)."""
        return self.dd.blend(rho)

    @staticmethod
    def _matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray | float:
        return M @ v
