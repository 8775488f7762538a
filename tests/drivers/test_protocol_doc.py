"""docs/protocol.md's hex examples are what the codec produces."""
from __future__ import annotations

import re
from pathlib import Path

from teapluck.drivers import protocol as P

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def test_doc_examples_match_codec() -> None:
    text = DOC.read_text()
    m = re.search(r"<!-- examples:begin.*?-->\n```text\n(.*?)```\n<!-- examples:end -->", text, re.S)
    assert m, "examples block missing from docs/protocol.md"
    assert m.group(1) == P.example_text(), (
        "docs/protocol.md is stale: regenerate with `python -m teapluck.drivers.protocol`")


def test_doc_wire_lines_decode() -> None:
    for line in P.example_text().splitlines():
        if line.strip().startswith("wire"):
            wire = bytes.fromhex(line.split(None, 1)[1])
            (pkt,) = P.Decoder().feed(wire)
            assert P.encode(pkt.msg, pkt.seq, pkt.time_us) == wire


def test_doc_names_every_type() -> None:
    text = DOC.read_text()
    for t in P.MESSAGES:
        assert f"0x{t:02x}" in text.lower()
