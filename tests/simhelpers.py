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
    from logmutate import mutate

    from teapluck.vocab.schemas import CHANNEL_ENCODINGS

    changed = 0

    def body(topic: str, data: bytes) -> bytes | None:
        nonlocal changed
        if edit is None or CHANNEL_ENCODINGS.get(topic) != "json":
            return data
        new = edit(topic, json.loads(data))
        if new is None:
            changed += 1
            return None
        nd = json.dumps(new, separators=(",", ":")).encode()
        changed += nd != bytes(data)
        return nd

    mutate(src, dst, body, chunk_size=chunk_size)
    return changed
