"""The bench node: records all bus traffic (candump format) and runs the RunControl protocol.

Commands arrive on stdin, one per line: `start`, `stop`, `abort`.  The node
broadcasts RunControl START, then RUNNING with the scene time every second,
and STOP/ABORT; it logs every frame (its own included) with python-can's
CanutilsLogWriter, the format `candump -L` writes and `canplayer` reads.
"""

from __future__ import annotations

import queue
import sys
import threading
from pathlib import Path

import can

from can_hil.can import frames as fr
from can_hil.can import sequence
from can_hil.can.bus import open_bus
from can_hil.can.frames import LEAD_S
from can_hil.emulator.node import ready
from can_hil.emulator.realtime import clock

RUNNING_PERIOD_S = 1.0


def run_bench(log_path: Path, run_id: int, channel_name: str = "vcan0") -> int:
    cmds: queue.Queue[str] = queue.Queue()

    def reader() -> None:
        for line in sys.stdin:
            cmds.put(line.strip())
        cmds.put("eof")

    clk = clock("bench")
    if clk.virtual:  # the clock master hands start/stop over with the wake-ups
        get_cmd = clk.command
    else:
        threading.Thread(target=reader, daemon=True).start()

        def get_cmd() -> str | None:
            try:
                return cmds.get_nowait()
            except queue.Empty:
                return None

    counter = sequence.AliveCounter()
    t0: float | None = None
    next_running = 0.0
    stop_at: float | None = None
    with (
        clk.bus(open_bus(receive_own_messages=True), own=True, frame_wake=False) as bus,
        open(log_path, "w") as fh,
    ):
        writer = can.CanutilsLogWriter(fh, channel=channel_name)
        # parse the DBC now: a first encode between reading the clock and sending START
        # would shift the bench's t0 (RUNNING's SceneTime) from the frame's by the parse
        fr.encode_run_control(0, fr.RunState.IDLE, run_id, 0.0)
        ready("bench")
        while True:
            msg = bus.recv(timeout=0.02)
            if msg is not None:
                writer.on_message_received(msg)
            t = clk.now()
            cmd = get_cmd() or ""
            if cmd == "start" and t0 is None:
                m = fr.encode_run_control(counter.next(), fr.RunState.START, run_id, 0.0)
                t = clk.now()  # the instant START goes out: scene time 0 is LEAD_S on
                bus.send(m)
                t0 = t + LEAD_S
                next_running = t0 + RUNNING_PERIOD_S
            elif cmd in ("stop", "abort", "eof") and stop_at is None:
                state = fr.RunState.ABORT if cmd == "abort" else fr.RunState.STOP
                scene = max(0.0, t - t0) if t0 is not None else 0.0
                bus.send(fr.encode_run_control(counter.next(), state, run_id, scene))
                stop_at = t + 0.3  # keep recording the last frames in flight
            if t0 is not None and stop_at is None and t >= next_running:
                bus.send(fr.encode_run_control(counter.next(), fr.RunState.RUNNING, run_id, t - t0))
                next_running += RUNNING_PERIOD_S
            if stop_at is not None and t >= stop_at:
                break
        writer.stop()
    return 0
