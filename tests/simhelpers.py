"""Helpers shared by tests: small simulated runs, and a tool to rewrite logs."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

from teapluck.runtime.config import Config


def small_config(**sections: dict[str, Any]) -> Config:
    """A quick simulated run: small camera, 3 plucks."""
    cfg = Config()
    cfg.update({"run": {"plucks": 3}, "camera": {"width": 320, "height": 240, "fps": 5.0},
                "sim": {"shoots": 6}})
    cfg.update(sections)
    return cfg.check()


def rewrite_log(src: Path, dst: Path, edit: Callable[[str, dict], dict | None] | None = None,
                chunk_size: int = 1 << 20) -> int:
    """Copy an MCAP log (metadata too), passing every JSON message through
    ``edit(topic, obj)`` (return the object to keep, possibly changed, or None
    to drop it), into chunks of ``chunk_size``. Returns how many messages were
    changed or dropped."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    changed = 0
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library=r.get_header().library)
        schemas: dict[int, int] = {}
        chans: dict[int, int] = {}
        for md in r.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        for schema, ch, msg in r.iter_messages(log_time_order=False):
            if ch.id not in chans:
                sid = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schemas[schema.id]
                chans[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid)
            data = msg.data
            if edit is not None and ch.message_encoding == "json":
                obj = json.loads(data)
                new = edit(ch.topic, obj)
                if new is None:
                    changed += 1
                    continue
                nd = json.dumps(new, separators=(",", ":")).encode()
                if nd != data:
                    changed += 1
                data = nd
            w.add_message(chans[ch.id], msg.log_time, data, msg.publish_time, msg.sequence)
        w.finish()
    return changed
