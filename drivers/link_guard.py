"""Checks of what a device (or a user) hands the serial driver, each with a
clear reason: an impossible TCP port, a HELLO_REPLY with limits no finger
can have, a HELLO_REPLY the codec cannot read, a device clock that jumps
back (a reset)."""
from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import urlsplit

from teapluck.drivers import protocol as P
from teapluck.drivers.finger import FingerConnectError

RESTART_BACK_US = 100_000
"""A device clock that goes back by more than this (and is no 32-bit wrap)
means the device restarted."""


@dataclass
class TypedDecoder(P.Decoder):
    """The codec's decoder, remembering the type byte of each malformed frame
    (a HELLO_REPLY the host cannot read is a protocol mismatch, not a baud rate)."""

    malformed_types: dict[int, int] = field(default_factory=dict)

    def _parse(self, chunk: bytes) -> P.Packet | None:
        before = self.malformed
        pkt = super()._parse(chunk)
        if pkt is None and self.malformed != before:
            body = P.cobs_decode(chunk)
            if body:
                self.malformed_types[body[0]] = self.malformed_types.get(body[0], 0) + 1
        return pkt


def check_url(url: str) -> None:
    """A clear error for a network URL whose TCP port cannot exist (pyserial's
    own message for it names neither the port nor the range)."""
    scheme = url.split("://", 1)[0].lower()
    if scheme not in ("socket", "rfc2217"):
        return
    try:
        port = urlsplit(url).port
    except ValueError:  # not a number, out of range, or a broken [IPv6] host
        port = None
    if port is None or not 1 <= port <= 65535:
        raise FingerConnectError(f"{url}: the TCP port must be a number within 1..65535 "
                                 f"(expected {scheme}://HOST:PORT)")


HELLO_LIMITS = (("max_speed", 1, 10_000_000), ("adc_bits", 1, 32), ("max_rate_hz", 10, 65535))
"""What a HELLO_REPLY may report (steps/s, bits, Hz): 0 steps/s or 0 bits is a
misconfigured firmware that would fail later as a lost link."""


def check_hello_limits(url: str, r: P.HelloReply) -> None:
    """A :class:`FingerConnectError` naming the field if the reply reports a limit out of :data:`HELLO_LIMITS`."""
    for what, lo, hi in HELLO_LIMITS:
        v = getattr(r, what)
        if not lo <= v <= hi:
            raise FingerConnectError(
                f"{url}: the device reports {what} {v} at the handshake (must be within "
                f"{lo}..{hi}): its firmware is misconfigured; this host will not drive it")
