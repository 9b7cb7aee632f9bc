"""The authenticated sensor data path on the bus: SecOC PDUs in CAN FD frames.

A secured frame is the classic 8-byte frame's data (E2E Profile 2 CRC and counter
included, built by frames.py as always) followed by the SecOC truncated freshness
value and truncated MAC (can.secoc), 20 bytes in a CAN FD frame with bit-rate switch.
SensorSample, SensorSampleDelivered and SensorAlive are secured; a sync PDU
(ID_SECOC_SYNC) carries the full freshness value for a receiver that restarted.

* sensor ECU: ``secure(frames.encode_sensor_sample(...), sender)``;
* shaper: ``classic_view(msg)`` to read Seq (no key), ``forward(msg)`` re-emits the
  bytes unchanged as SensorSampleDelivered;
* actuator ECU: ``Inbox.accept(msg)``: MAC and freshness first, then frames.decode of
  the classic view; a secured ID in a classic frame (a downgrade) is refused.

Wired into the emulator's processes when `enabled()` (`can-hil run --secoc`): the
sensor ECU (emulator/sensor_ecu.py) secures and sends the sync PDU, the shaper
(emulator/shaper.py) forwards, the actuator ECU (emulator/actuator_ecu.py) accepts
through an Inbox (docs/emulator.md, "Authenticated data path and attacks").
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import can

from can_hil.can import frames as fr
from can_hil.can import secoc

#: Set to "1" in the ECU processes' environment by `can-hil run --secoc`.
ENV = "CAN_HIL_SECOC"
ID_SECOC_SYNC = 0x091
SECURED_IDS = {
    fr.ID_SENSOR_SAMPLE: secoc.DATA_ID_SAMPLE,
    fr.ID_SENSOR_SAMPLE_DELIVERED: secoc.DATA_ID_SAMPLE,
    fr.ID_SENSOR_ALIVE: secoc.DATA_ID_ALIVE,
}
CLASSIC_LEN = 8


def enabled() -> bool:
    import os

    return os.environ.get(ENV) == "1"


def secure(msg: can.Message, sender: secoc.Sender) -> can.Message:
    """The CAN FD frame carrying msg's 8 bytes as an authenticated PDU."""
    data_id = SECURED_IDS[msg.arbitration_id]
    pdu = sender.protect(data_id, bytes(msg.data))
    n = secoc.fd_length(len(pdu))
    return can.Message(
        arbitration_id=msg.arbitration_id,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        data=pdu + bytes(n - len(pdu)),
        timestamp=msg.timestamp,
    )


def sync_frame(sender: secoc.Sender) -> can.Message:
    pdu = sender.sync_pdu()
    n = secoc.fd_length(len(pdu))
    return can.Message(
        arbitration_id=ID_SECOC_SYNC,
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
        data=pdu + bytes(n - len(pdu)),
    )


def classic_view(msg: can.Message) -> can.Message:
    """The 8-byte frame inside a secured one (what frames.decode reads); no check of the MAC."""
    return can.Message(
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        data=bytes(msg.data)[:CLASSIC_LEN],
        timestamp=msg.timestamp,
    )


def forward(msg: can.Message) -> can.Message:
    """The shaper's re-emission of a secured SensorSample: same bytes, ID 0x081."""
    if msg.arbitration_id != fr.ID_SENSOR_SAMPLE or msg.is_extended_id:
        raise ValueError(f"not a SensorSample frame: ID 0x{msg.arbitration_id:X}")
    return can.Message(
        arbitration_id=fr.ID_SENSOR_SAMPLE_DELIVERED,
        is_extended_id=False,
        is_fd=msg.is_fd,
        bitrate_switch=msg.bitrate_switch,
        data=bytes(msg.data),
    )


@dataclass
class Inbox:
    """The actuator ECU's receive side: authenticate, then decode; counts every rejection."""

    receiver: secoc.Receiver
    rejected: Counter = field(default_factory=Counter)
    #: the secured IDs this node consumes; the others (the sensor's own SensorSample,
    #: which shares the data ID of the delivered copy) are not verified, not applied
    consumes: frozenset[int] = frozenset({fr.ID_SENSOR_SAMPLE_DELIVERED, fr.ID_SENSOR_ALIVE})

    last_reason: str = ""  # of the latest rejection

    def _count(self, reason: str) -> None:
        self.rejected[reason] += 1
        self.last_reason = reason

    def _pdu_len(self) -> int:
        return CLASSIC_LEN + self.receiver.profile.overhead

    def accept(self, msg: can.Message) -> fr.Decoded | None:
        """Decoded (check .ok) for a data frame, None for a sync PDU or a rejected frame."""
        fid = msg.arbitration_id
        data = bytes(msg.data)
        self.last_reason = ""
        if fid == ID_SECOC_SYNC and not msg.is_extended_id:
            v = self.receiver.resync(data[: 8 + self.receiver.profile.mac_bits // 8])
            if not v.ok:
                self._count(f"sync_{v.reason.value if v.reason else '?'}")
            return None
        if fid not in SECURED_IDS or msg.is_extended_id or msg.is_error_frame:
            d = fr.decode(msg)
            if not d.ok:
                self._count(d.error.value if d.error else "?")
            return d
        if fid not in self.consumes:
            return None
        if not msg.is_fd:
            self._count("secoc_classic_frame")  # downgrade: secured ID without a MAC
            return None
        v = self.receiver.verify(SECURED_IDS[fid], data[: self._pdu_len()])
        if not v.ok:
            self._count(v.reason.value if v.reason else "?")
            return None
        d = fr.decode(classic_view(msg))
        if not d.ok:
            self._count(d.error.value if d.error else "?")
        return d
