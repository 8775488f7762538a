"""The worked examples of docs/protocol.md (sections 8 and 10): one frame of
every message, encoded by :mod:`.protocol`'s codec. The page's hex blocks are
generated from here (``python -m teapluck.drivers.protocol_examples``,
``... --v2``) and a test keeps them in step; the conformance suite sends them
to every device.
"""
from __future__ import annotations

from teapluck.drivers.protocol import (
    CRC,
    ERR,
    FLT,
    GRD,
    HEADER,
    MOVING,
    STALLED,
    Ack,
    ClearFaultMsg,
    crc16,
    encode,
    EStopMsg,
    Fault,
    Force,
    GuardDone,
    GuardedCloseMsg,
    Heartbeat,
    Hello,
    HelloReply,
    HomeMsg,
    Message,
    MoveToMsg,
    Nak,
    Ping,
    Pong,
    SetCalibrationMsg,
    SetForceLimitMsg,
    SetRateMsg,
    Status,
    StopMsg,
    SyncPullMsg,
    TareMsg,
    VelocityMsg,
)


EXAMPLES: tuple[tuple[str, Message, int, int], ...] = (
    ("HELLO", Hello(1), 1, 1_000),
    ("HELLO_REPLY", HelloReply(1, 1, 0, 0, 2000, 6000, 12, "teapluck-emu"), 0, 1_250),
    ("SET_RATE", SetRateMsg(2000, 100), 2, 2_000),
    ("SET_CALIBRATION", SetCalibrationMsg(200.0, 512.0), 3, 2_500),
    ("HEARTBEAT", Heartbeat(), 4, 50_000),
    ("PING", Ping(5), 5, 51_000),
    ("PONG", Pong(5), 9, 51_200),
    ("MOVE_TO", MoveToMsg(0, 1000, 4000.0), 6, 60_000),
    ("VELOCITY", VelocityMsg(0b101, 200.0), 7, 70_000),
    ("SYNC_PULL", SyncPullMsg(2000, 2000.0), 8, 80_000),
    ("STOP", StopMsg(0b011), 9, 90_000),
    ("ESTOP", EStopMsg(), 10, 100_000),
    ("HOME", HomeMsg(4000.0), 11, 110_000),
    ("TARE", TareMsg(), 12, 120_000),
    ("ACK", Ack(6, MoveToMsg.TYPE), 10, 60_120),
    ("NAK", Nak(7, VelocityMsg.TYPE, ERR["speed_range"]), 11, 70_120),
    ("FORCE", Force(1000, ((512, 0.0),)), 12, 1_000_000),
    ("FORCE (2 kHz, batch of 2)", Force(500, ((1312, 4.0), (1313, 4.005))), 13, 1_000_500),
    ("STATUS", Status(((1000, MOVING), (0, 0), (1000, MOVING | STALLED))), 14, 1_010_000),
    ("FAULT", Fault(FLT["watchdog"], 0, "watchdog"), 15, 1_300_000),
)
"""Version 1's examples (section 8 of docs/protocol.md)."""

EXAMPLES_V2: tuple[tuple[str, Message, int, int], ...] = (
    ("HELLO (v2 host)", Hello(2), 1, 1_000),
    ("HELLO_REPLY (v2 device)", HelloReply(2, 2, 0, 0, 2000, 6000, 12, "teapluck-emu"), 0, 1_250),
    ("SET_FORCE_LIMIT", SetForceLimitMsg(7.0), 4, 3_000),
    ("GUARDED_CLOSE", GuardedCloseMsg(0b101, 400.0, 4.0), 20, 500_000),
    ("GUARD_DONE (reached)", GuardDone(GRD["reached"], 1313, 4.005, (920, 0, 930)), 612, 812_000),
    ("GUARD_DONE (jaws closed on nothing)", GuardDone(GRD["limit"], 513, 0.005, (1200, 0, 1200)), 700, 900_000),
    ("CLEAR_FAULT", ClearFaultMsg(), 31, 2_000_000),
    ("FAULT (overforce)", Fault(FLT["overforce"], 0, "force 7.21 N > limit 7.00 N"), 640, 1_500_000),
    ("NAK (v2 message in a v1 session)", Nak(20, GuardedCloseMsg.TYPE, ERR["protocol_version"]), 40, 500_120),
)
"""Version 2's examples (section 10 of docs/protocol.md)."""


def _hex(b: bytes) -> str:
    return " ".join(f"{x:02x}" for x in b)


def example_text(examples: tuple[tuple[str, Message, int, int], ...] = EXAMPLES) -> str:
    """An examples block of docs/protocol.md, exactly (default: version 1's)."""
    lines = []
    for title, msg, seq, t_us in examples:
        body = HEADER.pack(msg.TYPE, seq, t_us) + msg.pack()
        lines.append(f"{title}: {msg!r}  seq={seq} time_us={t_us}")
        lines.append(f"  header   {_hex(body[:HEADER.size])}")
        lines.append(f"  payload  {_hex(body[HEADER.size:]) or '(none)'}")
        lines.append(f"  crc16    {_hex(CRC.pack(crc16(body)))}")
        lines.append(f"  wire     {_hex(encode(msg, seq, t_us))}")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":  # pragma: no cover - `python -m teapluck.drivers.protocol_examples [--v2]`
    import sys

    print(example_text(EXAMPLES_V2 if "--v2" in sys.argv[1:] else EXAMPLES), end="")
