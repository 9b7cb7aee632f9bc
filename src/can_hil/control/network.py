"""The scenario's network as the loop sees it: its bounds (h, tau_m, tau_M) and its
delay law.  One place for the simulator (`sim/`) and the emulator (`emulator/`) alike."""

from __future__ import annotations

from can_hil.control.busdelay import CanBusDelay
from can_hil.control.controller import Controller
from can_hil.control.delay import BoundedDelay
from can_hil.model.network import CanBusConfig
from can_hil.model.scenario import Scenario


def network_bounds(sc: Scenario, ctrl: Controller) -> tuple[float, float, float]:
    """(h, tau_m, tau_M) in s: the controller's network, its delay bounds overridden by the
    scenario's tau_m_s / tau_M_s where it sets them."""
    n = ctrl.network
    tau_m = n.tau_m if sc.tau_m_s is None else float(sc.tau_m_s)
    tau_M = n.tau_M if sc.tau_M_s is None else float(sc.tau_M_s)
    return n.h, tau_m, tau_M


def delay_law(sc: Scenario, h: float, tau_m: float, tau_M: float) -> BoundedDelay | CanBusDelay:
    """The scenario's delay law: BoundedDelay, or the CAN bus model (delay = "canbus",
    refused here with one line when its analysed worst case exceeds tau_M)."""
    if sc.delay == "canbus":
        return CanBusDelay(sc.canbus or CanBusConfig(), h, tau_m, tau_M, seed=sc.seed)
    return BoundedDelay(tau_m, tau_M, seed=sc.seed, distribution=sc.delay)
