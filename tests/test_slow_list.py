"""The slow list in conftest.py names tests by node id: a renamed or moved
test would silently lose its mark (and slow down the README's command)."""
from __future__ import annotations

import re
from pathlib import Path

from conftest import SLOW_TESTS

ROOT = Path(__file__).resolve().parents[1]


def test_every_slow_entry_names_a_test_that_exists() -> None:
    missing = []
    for nodeid in sorted(SLOW_TESTS):
        path, _, name = nodeid.partition("::")
        f = ROOT / path
        if not f.is_file() or not re.search(rf"^def {re.escape(name)}\(", f.read_text(), re.M):
            missing.append(nodeid)
    assert not missing, f"conftest.SLOW_TESTS names tests that do not exist: {missing}"
