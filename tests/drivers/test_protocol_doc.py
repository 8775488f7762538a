"""docs/protocol.md's hex examples are what the codec produces."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from teapluck.drivers import protocol as P
from teapluck.drivers import protocol_examples as X
from teapluck.vocab.faults import DEVICE_FAULTS

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
BLOCKS = [("examples", X.EXAMPLES, ""), ("examples-v2", X.EXAMPLES_V2, " --v2")]


@pytest.mark.parametrize("tag,examples,flag", BLOCKS, ids=["v1", "v2"])
def test_doc_examples_match_codec(tag, examples, flag) -> None:
    text = DOC.read_text()
    m = re.search(rf"<!-- {tag}:begin.*?-->\n```text\n(.*?)```\n<!-- {tag}:end -->", text, re.S)
    assert m, f"{tag} block missing from docs/protocol.md"
    assert m.group(1) == X.example_text(examples), (
        f"docs/protocol.md is stale: regenerate with `python -m teapluck.drivers.protocol_examples{flag}`")


@pytest.mark.parametrize("examples", [X.EXAMPLES, X.EXAMPLES_V2], ids=["v1", "v2"])
def test_doc_wire_lines_decode(examples) -> None:
    for line in X.example_text(examples).splitlines():
        if line.strip().startswith("wire"):
            wire = bytes.fromhex(line.split(None, 1)[1])
            (pkt,) = P.Decoder().feed(wire)
            assert P.encode(pkt.msg, pkt.seq, pkt.time_us) == wire


def test_doc_names_every_type() -> None:
    text = DOC.read_text()
    for t in P.MESSAGES:
        assert f"0x{t:02x}" in text.lower()


def test_v2_examples_cover_every_v2_message() -> None:
    v2 = {c for c in P.MESSAGES.values() if c.VERSION == 2}
    assert v2 <= {type(m) for _, m, _, _ in X.EXAMPLES_V2}
    assert {DEVICE_FAULTS[m.code] for _, m, _, _ in X.EXAMPLES_V2 if isinstance(m, P.Fault)} == {"overforce"}
