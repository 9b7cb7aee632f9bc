"""The actuator side of the network: event-driven ZOH and the delayed controller state.

A delivered packet (i_k, y(i_k h)) is held by the ZOH from its arrival step
until the next one.  The controller's delayed state xt(t - eta(t)) of eq. 12
is the state recorded at a sampling instant: on the j-th piece
[t_k + (j-1) h, t_k + j h) after the arrival t_k of packet i_k,
t - eta(t) = i_k h + (j-1) h.  The states at the sampling instants live in a
ring indexed by the sample index; a lookup whose slot has been overwritten
(or never written) reads zero and is counted as missing history.

`SampleHistory` is this bookkeeping, once: the offline simulator, the numpy
runtime of the actuator ECU (control.runtime.DofcRuntime) and the reference
trajectory of the generated C use it; the C step mirrors it line by line.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Ring length (sampling instants) of the controller-state history: runtime, C and simulator.
DEFAULT_HISTORY = 64


def delayed_sample_index(i_k: Any, k_arrival: Any, k: Any, steps_per_sample: int) -> Any:
    """Sample index whose controller state is xt(t - eta(t)) at step k (eq. 12).

    Scalars (SampleHistory) or integer arrays over a batch of loops (sim.batch).

    On the j-th piece [t_k + (j-1) h, t_k + j h) after the arrival t_k of
    packet i_k, t - eta(t) = i_k h + (j-1) h.
    """
    return i_k + (k - k_arrival) // steps_per_sample


def starts_piece(k, k_arrival, steps_per_sample: int):
    """True where step k starts a piece of eq. 12 after the arrival step k_arrival.

    Scalars (SampleHistory) or arrays over a batch of loops (sim.batch)."""
    return (k - k_arrival) % steps_per_sample == 0


def ring_slot(i, length: int):
    """Ring slot of sample index i (scalar or array)."""
    return i % length


def read_state(d, tag, start_sample):
    """(usable, missing) for delayed index d whose ring slot holds the tag `tag`.

    A state before start_sample (a restart) reads zero and is not missing; an
    overwritten or never written slot reads zero and is counted as missing.
    Scalars or arrays."""
    live = d >= start_sample
    hit = tag == d
    return live & hit, live & np.logical_not(hit)


def ring_length(h: float, tau_M: float, minimum: int = DEFAULT_HISTORY) -> int:
    """The smallest power of two >= `minimum` that holds a delay of tau_M (s) at period h (s).

    The delayed state of eq. 12 is at most ceil(tau_M / h) + 1 samples old."""
    need = math.ceil(tau_M / h - 1e-9) + 2
    n = max(int(minimum), need)
    return 1 << (n - 1).bit_length()


class SampleHistory:
    """ZOH of the last delivered packet plus the ring of controller states (eq. 12).

    nc: controller states; ny: measurements; sps: steps per sampling period;
    length: ring slots (sampling instants).  Before the first packet the ZOH
    holds zero and the delayed state is zero (x0 = 0); so is every state
    recorded before `start_sample` (set by restart()).
    """

    def __init__(self, nc: int, ny: int, sps: int, length: int = DEFAULT_HISTORY) -> None:
        self.nc, self.ny, self.sps = int(nc), int(ny), int(sps)
        self.states = np.zeros((int(length), self.nc))
        self.tags = np.full(int(length), -1, dtype=np.int64)
        self._zero = np.zeros(self.nc)
        self.reset()

    def reset(self) -> None:
        """Empty ring and ZOH, no packet delivered, no missing history counted."""
        self.states[:] = 0.0
        self.tags[:] = -1
        self.yt = np.zeros(self.ny)
        self.i_k: int | None = None
        self.k_arr = 0
        self.missing = 0
        self.start_sample = 0

    def restart(self, k: int) -> None:
        """A fresh controller at step k: empty ring and ZOH; states before now read zero."""
        self.reset()
        self.start_sample = -(-int(k) // self.sps)

    def record(self, i: int, xt: np.ndarray) -> None:
        """Remember xt(i h), the controller state at sampling instant i."""
        slot = ring_slot(i, self.tags.size)
        self.states[slot] = xt
        self.tags[slot] = i

    def deliver(self, seq: int, y: np.ndarray, k: int) -> None:
        """Packet (seq, y(seq h)) arrives at step k; the ZOH releases it at once."""
        self.i_k = int(seq)
        self.k_arr = int(k)
        self.yt = np.asarray(y, dtype=float).copy()

    def new_piece(self, k: int) -> bool:
        """True if step k starts a piece of eq. 12 (the delayed index may change)."""
        return self.i_k is not None and starts_piece(k, self.k_arr, self.sps)

    def delayed(self, k: int) -> np.ndarray:
        """xt(t - eta(t)) at step k; zero (and counted as missing) if the ring lost it."""
        if self.i_k is None:
            return self._zero
        d = delayed_sample_index(self.i_k, self.k_arr, k, self.sps)
        slot = ring_slot(d, self.tags.size)
        # read_state() on Python scalars (this runs every step: no numpy scalar ops)
        if d < self.start_sample:
            return self._zero
        if int(self.tags[slot]) == d:
            return self.states[slot]
        self.missing += 1
        return self._zero
