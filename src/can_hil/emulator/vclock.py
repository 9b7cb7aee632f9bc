"""Lock-step virtual time for `can-hil run --clock virtual`.

The same node processes run on the same bus (frames go over python-can, the
bench logs them in bus.log, every node decodes them through the DBC), but time
is a number the orchestrator's clock master advances, in integer nanoseconds
(exact comparisons: two instants computed in float by different nodes, e.g.
t0 + k dt and t0 + i h + dt / 2, round to the same integer).  Time advances
only when every node has finished its work at the current instant, so a run
gives the same result on any host, faster or slower than real time.

Protocol: one AF_UNIX SOCK_SEQPACKET socketpair per node (the node's end is
inherited as the descriptor CAN_HIL_CLOCK_FD), one message per packet:

    node -> master   HELLO <own>          own 1: the node receives its own frames (bench)
                     WAIT <t_ns> <f> <m>  turn done, m frames sent; wake at t_ns, or
                                          (f = 1) as soon as a frame reaches it
                     EXIT <m>             turn done, m frames sent, the node is leaving
                     OK                   drained
    master -> node   GO <T_ns> [cmd..]    run now, at instant T (cmd: bench start/stop)
                     DRAIN <n> <T_ns>     receive the next n frames from the bus, sent at T

The master runs one node at a time: the earliest wake instant, ties in a fixed
role order (bench, actuator, rig, sensors, shaper, injector).  After a turn in
which a node sent m frames, every other node (the bench its own too) receives
exactly those m frames from the bus before anything else runs, and dates them
T, the instant they were sent; nodes waiting for frames then run at the same
T (a delta cycle).  Counting frames makes the barrier exact on any bus that
delivers each sender's frames in order (vcan, udp_multicast on loopback, a real
adapter), and draining after every turn gives every node the same total order
of frames, whatever the kernel does between senders.

Why frame counts on a side channel and not a tick frame on the bus: a tick per
instant (about 20 000 per 10 s) would multiply the bus load, appear in bus.log
and in the bus-load figures (which must read as in real time), and a node could
not tell from the bus alone whether a frame sent at the same instant is still
in flight.  The side channel carries only counts and instants; the bus carries
exactly the frames a real-time run carries.

Why one node at a time and not every node due at an instant at once: the nodes of
one instant rarely coincide (the actuator steps at k dt, the rig at (k + 1/2) dt,
the sensors at i h + dt / 2), and a fixed order makes the order of their frames,
hence every receiver's processing order, the same on every run.  The master is a
loop in the orchestrator's own process (it blocks on one node at a time, so a thread
would buy nothing).  The stall monitor, a witness of real-time stalls, does not run.

A node that waits for the master longer than NODE_TIMEOUT_S of real time, or
for a frame the count says is on the bus longer than DRAIN_TIMEOUT_S, stops
with a clear error; so does the master when a node stays silent (a hang) or
dies, and when every node waits for a frame nobody will send (a deadlock).
"""

from __future__ import annotations

import atexit
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

START_NS = 1_000_000_000  # virtual time of the first instant (a stamp of 0 reads "none")
NEVER = 1 << 62
NODE_TIMEOUT_S = 120.0  # real time a node waits for the master's next word
DRAIN_TIMEOUT_S = 10.0  # real time a node waits for a frame the master counted
TURN_TIMEOUT_S = 120.0  # real time the master waits for a node's turn to end
MSG = 4096

# the order of nodes due at one instant: the actuator's step at k dt reads what arrived
# before it (a frame sent at exactly k dt is applied at k + 1, as actuator_ecu.arrival_step
# does in real time); the rig at (k + 1/2) dt before the sensor sampling that step
ORDER = ("bench", "actuator", "rig", "sensor", "shaper", "inject")


def to_ns(t: float) -> int:
    """Seconds (float) to integer nanoseconds of virtual time."""
    return round(t * 1e9)


class VirtualClockError(RuntimeError):
    pass


class VirtualClock:
    """A node's side: the Clock interface of emulator/realtime.py on virtual time."""

    virtual = True
    name = "virtual"

    def __init__(self, fd: int, role: str = "", own: bool = False) -> None:
        self.sock = socket.socket(fileno=fd)
        self.role = role
        self.T = START_NS
        self.sent = 0
        self.buf: deque[can.Message] = deque()
        self.cmds: deque[str] = deque()
        self.raw: Any = None
        self.frame_wake = True
        self.own = own
        self.closed = False
        self.said_hello = False
        atexit.register(self.close)

    # --- the Clock interface ---
    def now(self) -> float:
        return self.T / 1e9

    def sleep_until(self, deadline: float) -> float:
        d = to_ns(deadline)
        if d > self.T:
            self._wait(d, False)
        return self.now()

    def sleep(self, seconds: float) -> None:
        self._wait(max(self.T + 1, to_ns(self.now() + seconds)), False)

    def bus(self, bus: Any, own: bool = False, frame_wake: bool = True) -> VirtualBus:
        """Wrap the node's bus: sends are counted, receives come from the drained frames.

        own: the bus also receives this node's own frames; frame_wake: a blocking recv
        ends at the first frame (else it waits out its timeout: the bench)."""
        self.raw, self.own, self.frame_wake = bus, own, frame_wake
        return VirtualBus(self, bus)

    def rx(self, msg: can.Message) -> float:
        return float(msg.timestamp)

    def wall_offset(self) -> float:
        return 0.0

    def command(self) -> str | None:
        return self.cmds.popleft() if self.cmds else None

    # --- the protocol ---
    def _send(self, text: str) -> None:
        if not self.said_hello:
            self.said_hello = True
            self.sock.sendall(f"HELLO {int(self.own)}".encode())
        self.sock.sendall(text.encode())

    def _wait(self, t_ns: int, frame_wake: bool) -> None:
        if self.closed:
            raise VirtualClockError("virtual clock: used after the node left")
        self._send(f"WAIT {t_ns} {int(frame_wake)} {self.sent}")
        self.sent = 0
        self.sock.settimeout(NODE_TIMEOUT_S)
        while True:
            try:
                data = self.sock.recv(MSG)
            except TimeoutError:
                raise VirtualClockError(
                    f"virtual clock: no word from the clock master within {NODE_TIMEOUT_S:.0f} s"
                ) from None
            if not data:
                raise VirtualClockError("virtual clock: the clock master is gone")
            parts = data.decode().split()
            if parts[0] == "GO":
                self.T = int(parts[1])
                self.cmds.extend(parts[2:])
                return
            if parts[0] == "DRAIN":
                self._drain(int(parts[1]), int(parts[2]))
                self.sock.sendall(b"OK")
            else:
                raise VirtualClockError(f"virtual clock: unknown message {parts[0]!r}")

    def _drain(self, n: int, t_ns: int) -> None:
        if self.raw is None:
            raise VirtualClockError("virtual clock: frames to drain before the bus was opened")
        end = time.monotonic() + DRAIN_TIMEOUT_S
        got = 0
        while got < n:
            left = end - time.monotonic()
            msg = self.raw.recv(timeout=max(left, 0.0)) if left > 0 else None
            if msg is None:
                raise VirtualClockError(
                    f"virtual clock: {self.role or 'node'} received {got} of the {n} frames "
                    f"sent at {t_ns / 1e9:.9f} s within {DRAIN_TIMEOUT_S:.0f} s (a bus that "
                    "drops frames?)"
                )
            msg.timestamp = t_ns / 1e9
            self.buf.append(msg)
            got += 1

    def recv(self, timeout: float | None) -> can.Message | None:
        if self.buf:
            return self.buf.popleft()
        if timeout is not None and timeout <= 0:
            return None
        t = NEVER if timeout is None else max(self.T + 1, to_ns(self.now() + timeout))
        self._wait(t, self.frame_wake)
        return self.buf.popleft() if self.buf else None

    def close(self) -> None:
        """Leave: the master stops scheduling this node (at exit, by atexit)."""
        if self.closed:
            return
        self.closed = True
        try:
            self._send(f"EXIT {self.sent}")
            self.sock.close()
        except OSError:
            pass


class VirtualBus:
    """A node's bus on virtual time: python-can underneath, sends counted, receives from
    the frames the master had the node drain (stamped with the instant they were sent)."""

    def __init__(self, clk: VirtualClock, bus: Any) -> None:
        self.clk, self.raw = clk, bus

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.raw.send(msg, timeout)
        self.clk.sent += 1

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.clk.recv(timeout)

    def shutdown(self) -> None:
        self.raw.shutdown()

    def __enter__(self) -> VirtualBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.raw, name)


# --- the master (in the orchestrator) ---


@dataclass
class _Node:
    role: str
    sock: socket.socket
    rank: int
    alive: Callable[[], bool]
    wake: int = NEVER
    frame_wake: bool = False
    own: bool = False
    joined: bool = False
    left: bool = False
    expected_exit: bool = False
    cmds: list[str] = field(default_factory=list)
    turns: int = 0


def rank(role: str) -> int:
    base = role.partition("-")[0]
    return ORDER.index(base) if base in ORDER else len(ORDER)


class VirtualMaster:
    """The clock master: runs the nodes one turn at a time in virtual time order."""

    def __init__(self) -> None:
        self.nodes: list[_Node] = []
        self.T = START_NS
        self.frames = 0
        self.turns = 0
        self.seq = 0  # insertion order among nodes of equal rank (sensor-FL .. sensor-RR)
        self.exit_hook: Callable[[str], None] | None = None
        self.wall_s: float | None = None  # real time the run took (set by the orchestrator)

    def add(self, role: str, sock: socket.socket, alive: Callable[[], bool]) -> None:
        """A node's socket end; alive() tells whether its process still runs."""
        self.seq += 1
        nd = _Node(role, sock, rank(role) * 1000 + self.seq, alive)
        sock.settimeout(0.5)
        self.nodes.append(nd)

    def node(self, role: str) -> _Node:
        return next(n for n in self.nodes if n.role == role and not n.left)

    def post(self, role: str, cmd: str, at_ns: int) -> None:
        """Hand `cmd` to a node with a wake-up at at_ns (or earlier, at its own wake)."""
        nd = self.node(role)
        nd.cmds.append(cmd)
        nd.wake = min(nd.wake, at_ns)

    def _read(self, nd: _Node, what: str) -> list[str]:
        end = time.monotonic() + TURN_TIMEOUT_S
        while True:
            try:
                data = nd.sock.recv(MSG)
            except TimeoutError:
                if not nd.alive():
                    data = b""
                elif time.monotonic() > end:
                    raise VirtualClockError(
                        f"virtual clock: the {nd.role} said nothing for {TURN_TIMEOUT_S:.0f} s "
                        f"of real time ({what})"
                    ) from None
                else:
                    continue
            except OSError:
                data = b""
            if not data:
                nd.left = True
                if nd.expected_exit:
                    return ["EXIT", "0"]
                raise VirtualClockError(
                    f"virtual clock: the {nd.role} died ({what}, virtual time {self.T / 1e9:.6f} s)"
                )
            parts = data.decode().split()
            if parts[0] == "HELLO":
                nd.own = parts[1] == "1"
                continue
            return parts

    def _settle(self, nd: _Node, parts: list[str]) -> int:
        """A node's end-of-turn message: its next wake; returns the frames it sent."""
        if parts[0] == "WAIT":
            nd.wake, nd.frame_wake = int(parts[1]), parts[2] == "1"
            if nd.cmds:
                nd.wake = self.T
            return int(parts[3])
        if parts[0] == "EXIT":
            nd.left = True
            nd.wake = NEVER
            return int(parts[1])
        raise VirtualClockError(f"virtual clock: the {nd.role} sent {parts[0]!r}")

    def join(self, nd: _Node) -> None:
        """Wait for a new node's first WAIT (it has opened its bus and is ready)."""
        self._broadcast(nd, self._settle(nd, self._read(nd, "starting")))
        nd.joined = True

    def _broadcast(self, sender: _Node, m: int) -> None:
        """The m frames `sender` sent at T: every other node receives them before going on."""
        if m <= 0:
            return
        self.frames += m
        to = [
            n
            for n in self.nodes
            if n.joined and not n.left and (n is not sender or n.own) and not n.expected_exit
        ]
        for n in to:
            n.sock.sendall(f"DRAIN {m} {self.T}".encode())
        for n in to:
            parts = self._read(n, f"draining {m} frames")
            if parts[0] != "OK":
                raise VirtualClockError(f"virtual clock: the {n.role} sent {parts[0]!r}")
            if n.frame_wake:
                n.wake = min(n.wake, self.T)

    def remove(self, role: str) -> None:
        """A node killed between turns (fault injection): no more turns, frames or drains."""
        nd = self.node(role)
        nd.expected_exit = True
        nd.left = True

    def run(
        self,
        actions: list[tuple[int, Callable[[], None]]] | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> None:
        """Run every node to its end.

        actions: (instant ns, callable) done when virtual time reaches the instant, before
        any turn there (kill or start a node); progress(T) is called as time moves on."""
        todo = sorted(actions or [], key=lambda a: a[0])
        for nd in self.nodes:
            if not nd.joined:
                self.join(nd)
        while True:
            live = [n for n in self.nodes if not n.left]
            if not live:
                return
            t_next = min(n.wake for n in live)
            if todo and todo[0][0] <= t_next:
                at, act = todo.pop(0)
                self.T = max(self.T, at)
                act()
                for nd in self.nodes:
                    if not nd.joined and not nd.left:
                        self.join(nd)
                continue
            if t_next >= NEVER:
                waiting = ", ".join(n.role for n in live)
                raise VirtualClockError(
                    f"virtual clock: deadlock at {self.T / 1e9:.6f} s: {waiting} wait for "
                    "frames nobody sends"
                )
            nd = min((n for n in live if n.wake == t_next), key=lambda n: n.rank)
            if progress is not None and t_next > self.T:
                progress(t_next)
            self.T = t_next
            cmds, nd.cmds = nd.cmds, []
            nd.sock.sendall(" ".join(["GO", str(self.T), *cmds]).encode())
            nd.turns += 1
            self.turns += 1
            m = self._settle(nd, self._read(nd, f"its turn at {self.T / 1e9:.6f} s"))
            self._broadcast(nd, m)
            if nd.left:
                self.on_exit(nd)

    def on_exit(self, nd: _Node) -> None:
        """A node left: calls exit_hook(role) (the orchestrator tells the bench to stop)."""
        if self.exit_hook is not None:
            self.exit_hook(nd.role)
