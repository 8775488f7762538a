"""docs/api.md's snippets run as written, in order, in an empty folder."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from teapluck.vision.dataset import default_root

DOC = Path(__file__).resolve().parent.parent / "docs" / "api.md"


def snippets() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", DOC.read_text(encoding="utf-8"), re.S | re.M)


def test_api_doc_snippets_run(tmp_path, monkeypatch, capsys):
    blocks = snippets()
    assert len(blocks) >= 5
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "api_doc"}
    for i, code in enumerate(blocks):
        if "default_root()" in code and default_root() is None:
            pytest.skip("the tea_shoot data set is absent (../shared/data/tea_shoot or $TEAPLUCK_TEA_SHOOT): "
                        "the vision snippet did not run")
        exec(compile(code, f"{DOC}:snippet{i + 1}", "exec"), ns)
    out = capsys.readouterr().out
    assert "control.clamp_force_n: must be within 3.0..4.0 N" in out and "OK" in out
    assert (tmp_path / "run.mcap").exists() and (tmp_path / "t158.mcap").exists()
