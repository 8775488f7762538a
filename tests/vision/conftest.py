import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tea_shoot() -> Path:
    env = os.environ.get("TEAPLUCK_TEA_SHOOT")
    p = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data" / "tea_shoot"
    if not (p / "images").is_dir():
        pytest.skip(f"tea_shoot data set not found at {p} (set TEAPLUCK_TEA_SHOOT)")
    return p
