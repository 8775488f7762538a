"""The real ARM image booted in QEMU's netduinoplus2 (STM32F405): it answers HELLO on
USART1 (a pty), streams STATUS and FORCE, and trips its watchdog when the host goes silent.
Skipped, with one line saying why, where qemu-system-arm or the ARM toolchain is absent."""
from __future__ import annotations

import re
import shutil
import subprocess
import time

import pytest
import serial

from teapluck.drivers import protocol as P
from teapluck.vocab.faults import DEVICE_FAULTS


@pytest.fixture
def qemu_port(arm_elf):
    if shutil.which("qemu-system-arm") is None:
        pytest.skip("qemu-system-arm not installed: the ARM image is not booted "
                    "(apt-get install -y qemu-system-arm)")
    q = subprocess.Popen(["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none",
                          "-serial", "pty", "-kernel", str(arm_elf)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert q.stdout is not None
        line = q.stdout.readline()
        m = re.search(r"(/dev/pts/\d+)", line)
        assert m, f"qemu did not give a pty: {line!r}"
        yield m.group(1)
    finally:
        q.terminate()
        try:
            q.wait(timeout=10)
        except subprocess.TimeoutExpired:
            q.kill()
            q.wait()


def test_arm_image_answers_hello_streams_and_trips_its_watchdog(qemu_port) -> None:
    s = serial.Serial(qemu_port, 921600, timeout=0.02)
    dec, got, seq = P.Decoder(), [], 1
    try:
        deadline = time.monotonic() + 60  # a loaded machine runs the guest slowly
        s.write(P.encode(P.Hello(2), seq, 0))
        next_hb = 0.0
        while time.monotonic() < deadline:
            got += dec.feed(s.read(4096))
            if time.monotonic() >= next_hb:  # HELLO until answered, then heartbeats
                seq += 1
                s.write(P.encode(P.Heartbeat() if any(isinstance(p.msg, P.HelloReply) for p in got)
                                 else P.Hello(2), seq, 0))
                next_hb = time.monotonic() + 0.02
            if sum(isinstance(p.msg, P.Status) for p in got) >= 3:
                break
        (reply,) = [p.msg for p in got if isinstance(p.msg, P.HelloReply)][:1]
        assert reply.protocol == 2 and reply.name == "teapluck-fw" and reply.adc_bits == 12
        status = [p for p in got if isinstance(p.msg, P.Status)]
        assert len(status) >= 3 and all(p.msg.motors == ((0, 0), (0, 0), (0, 0)) for p in status)
        assert any(isinstance(p.msg, P.Force) for p in got)
        last_us = got[-1].time_us
        fault = None
        deadline = time.monotonic() + 60
        while fault is None and time.monotonic() < deadline:  # the host goes silent
            fault = next((p for p in dec.feed(s.read(4096)) if isinstance(p.msg, P.Fault)), None)
        assert fault is not None, "no FAULT watchdog from the ARM image after the host went silent"
        assert DEVICE_FAULTS[fault.msg.code] == "watchdog"
        assert 250_000 <= fault.time_us - last_us + 25_000 and fault.time_us - last_us <= 250_000 + 25_000
        assert dec.crc_errors == 0
    finally:
        s.close()
