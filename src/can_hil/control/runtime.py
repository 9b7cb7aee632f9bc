"""The actuator-side controller at a fixed step, and the one factory that picks its backend.

`ControllerRuntime` is the interface the actuator ECU and the step-by-step
simulator drive: on_sample() when a packet is delivered, step() once per
controller step, enter_safe()/exit_safe() around a safe-state episode.  Two
implementations: `DofcRuntime` (numpy, float64) and the generated C step
behind ctypes (can_hil.firmware.runtime.CDofcRuntime); the factory that
builds either is can_hil.firmware.runtime.make_runtime.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from can_hil.control.dofc import DiscreteDofc
from can_hil.control.history import DEFAULT_HISTORY, SampleHistory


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


class DofcRuntime:
    """The numpy controller at a fixed step: event-driven ZOH, history, DOFC.

    The actuator ECU calls on_sample() when a packet is delivered and step()
    once per controller step; the offline simulator uses the same pieces
    (DiscreteDofc.blend, SampleHistory) in a batched loop and is tested against
    this class.  Before the first packet ytilde = 0 and the delayed state is 0
    (x0 = 0).
    """

    def __init__(self, dd: DiscreteDofc, history: int = DEFAULT_HISTORY) -> None:
        self.dd = dd
        self.nc = dd.controller.nc
        self.sps = dd.steps_per_sample
        self.hist = SampleHistory(self.nc, dd.K.shape[2] - 2 * self.nc, self.sps, history)
        self.reset()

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

    def step(self, rho: float) -> float:
        """Advance one step with the measured rho; returns u[k] (N) for [k dt, (k+1) dt)."""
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
