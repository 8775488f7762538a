"""Fixtures for the replay tests.

Tests of the replay machinery use logs recorded *now* by the golden sources
(``tests/golden/regenerate.py``), not the committed golden logs: those pin
the machine, and only ``test_golden.py`` should fail when it changes.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
FRESH = ("sim_basic", "sim_png", "sim_slip", "sim_clamp_timeout", "sim_stop")


def golden_sources():
    spec = importlib.util.spec_from_file_location("golden_regenerate", GOLDEN / "regenerate.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def rechunk(src: Path, dst: Path, chunk_size: int = 16 << 10) -> Path:
    """Copy an MCAP log message for message into small zstd chunks (as a long
    live run has), keeping its metadata."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library=r.get_header().library)
        for md in r.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        chans: dict[int, int] = {}
        schemas: dict[int, int] = {}
        for schema, ch, msg in r.iter_messages(log_time_order=False):
            if ch.id not in chans:
                sid = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schemas[schema.id]
                chans[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid)
            w.add_message(chans[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return dst


@pytest.fixture(scope="session")
def logs(tmp_path_factory) -> Path:
    """A folder of freshly recorded small sim logs: ``logs / "sim_basic.mcap"`` ..."""
    folder = tmp_path_factory.mktemp("fresh")
    golden_sources().regenerate(list(FRESH), folder=folder)
    return folder


@pytest.fixture(scope="session")
def chunky(logs, tmp_path_factory) -> Path:
    """sim_basic in ~16 KB chunks."""
    return rechunk(logs / "sim_basic.mcap", tmp_path_factory.mktemp("chunky") / "chunky.mcap")
