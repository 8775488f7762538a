"""The log's schemas cannot drift: they are generated from the message
dataclasses, every message of the golden logs (and of logs recorded now)
fits its channel's schema under a real JSON Schema validator, the reader's
fast check agrees with that validator, and ``docs/log-format.md`` is
generated from the same place."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

jsonschema = pytest.importorskip("jsonschema", reason="jsonschema (the [test] extra) is not installed")

from teapluck.replays.logs import LogReader
from teapluck.runtime import schemadoc
from teapluck.vocab import messages, schemas

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = sorted((ROOT / "tests" / "golden").glob("*.mcap"))


def _validators(strict: bool = True) -> dict[str, object]:
    out = {}
    for t in schemas.JSON_TOPICS:
        s = schemas.channel_schema(t, strict)
        jsonschema.Draft202012Validator.check_schema(s)
        out[t] = jsonschema.Draft202012Validator(s)
    return out


def _json_messages(paths) -> list[tuple[str, object]]:
    out = []
    for p in paths:
        r = LogReader(p)
        out += [(m.topic, m.data) for m in r.messages() if m.topic in schemas.CHANNEL_TITLES]
        assert not r.problems, (p, r.problems)
    return out


@pytest.fixture(scope="module")
def golden_messages():
    assert GOLDEN, "no golden logs"
    return _json_messages(GOLDEN)


def test_every_golden_message_fits_its_channels_schema(golden_messages):
    v = _validators()
    seen = set()
    for topic, obj in golden_messages:
        errors = list(v[topic].iter_errors(obj))
        assert not errors, (topic, obj, errors[0].message)
        seen.add(topic)
    assert seen == set(schemas.JSON_TOPICS), "every channel is exercised"


def test_logs_recorded_now_fit_and_carry_these_schemas(tmp_path):
    """A run of today's code (every fault the golden sources inject): its
    messages fit, and its schema records are the generated schemas."""
    import importlib.util

    from mcap.reader import make_reader

    spec = importlib.util.spec_from_file_location("golden_regenerate", ROOT / "tests" / "golden" / "regenerate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    names = ["sim_basic", "sim_slip", "sim_link_lost", "sim_device_fault"]
    paths = mod.regenerate(names, folder=tmp_path)
    v = _validators()
    for topic, obj in _json_messages(paths):
        errors = list(v[topic].iter_errors(obj))
        assert not errors, (topic, obj, errors[0].message)
    with open(paths[0], "rb") as fh:
        summary = make_reader(fh).get_summary()
    stored = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    for topic in schemas.JSON_TOPICS:
        assert stored[topic].encoding == "jsonschema" and stored[topic].name == schemas.CHANNEL_TITLES[topic]
        assert stored[topic].data == schemas.channel_schema_bytes(topic)


_ODD = [None, True, False, 0, -1, 1 << 63, -(1 << 63) - 1, (1 << 63) - 1, 10 ** 400, 0.5, -1e30, 1e308,
        float("inf"), "", "far", [], [1], [1, 2, 3, 4], {}, {"x": 1}, [[[]]]]


def _mutations(obj, rng, n):
    """Copies of ``obj`` with one value somewhere replaced, a key dropped or added."""
    def paths(o, at=()):
        yield at
        if isinstance(o, dict):
            for k, v in o.items():
                yield from paths(v, at + (k,))
        elif isinstance(o, list):
            for i, v in enumerate(o):
                yield from paths(v, at + (i,))
    every = list(paths(obj))
    for _ in range(n):
        new = json.loads(json.dumps(obj))
        at = every[int(rng.integers(len(every)))]
        parent = new
        for k in at[:-1]:
            parent = parent[k]
        what = int(rng.integers(3))
        if not at:
            new = _ODD[int(rng.integers(len(_ODD)))]
        elif what == 0:
            parent[at[-1]] = _ODD[int(rng.integers(len(_ODD)))]
        elif what == 1 and isinstance(parent, dict):
            del parent[at[-1]]
        elif isinstance(parent, dict):
            parent["extra_field"] = 1
        else:
            parent.append(parent[at[-1]])
        yield new


@pytest.mark.parametrize("strict", [False, True])
def test_the_fast_check_agrees_with_jsonschema(golden_messages, strict):
    v = _validators(strict)
    fast = {t: schemas.compile_schema(schemas.channel_schema(t, strict)) for t in schemas.JSON_TOPICS}
    rng = np.random.default_rng(19)
    firsts: dict[str, list] = {}
    for topic, obj in golden_messages:
        group = firsts.setdefault(topic + str(obj.get("kind", obj.get("name", ""))), [])
        if len(group) < 3:
            group.append((topic, obj))
    checked = bad = 0
    for group in firsts.values():
        for topic, obj in group:
            for m in [obj, *_mutations(obj, rng, 60)]:
                want = v[topic].is_valid(m)
                try:
                    fast[topic](m, "")
                    got = True
                except schemas.Invalid:
                    got = False
                assert got == want, (topic, m)
                checked += 1
                bad += not want
    assert checked > 1000 and 0.2 * checked < bad < checked


def test_a_field_added_to_a_message_reaches_its_schema_and_fails_the_doc(monkeypatch):
    """Adding a field to a message dataclass changes the channel's schema;
    the documentation cannot be generated until the field is described,
    and then it differs from the page until the page is regenerated."""
    @dataclasses.dataclass(frozen=True)
    class Attempt(messages.Attempt):
        grip_mm: float = 0.0

    monkeypatch.setitem(messages.OUTPUT_MESSAGES, "attempt", Attempt)
    schemas._channel_schema.cache_clear()
    schemas.validator.cache_clear()
    try:
        s = schemas.channel_schema("/machine/attempt")
        assert "grip_mm" in s["properties"]
        with pytest.raises(KeyError, match="grip_mm"):
            schemadoc.tables()
        monkeypatch.setitem(schemadoc.FIELD_DOCS, "grip_mm", "how wide the jaws were")
        doc = (ROOT / "docs" / "log-format.md").read_text(encoding="utf-8")
        assert schemadoc.block() not in doc
    finally:
        monkeypatch.undo()
        schemas._channel_schema.cache_clear()
        schemas.validator.cache_clear()
    assert "grip_mm" not in schemas.channel_schema("/machine/attempt")["properties"]


def test_a_field_the_writer_adds_without_the_dataclass_fails_the_strict_schema(golden_messages):
    v = _validators()
    topic, obj = next((t, o) for t, o in golden_messages if t == "/machine/transition")
    assert not v[topic].is_valid({**obj, "new_field": 1})


def test_the_doc_is_generated_from_the_schemas():
    doc = (ROOT / "docs" / "log-format.md").read_text(encoding="utf-8")
    assert schemadoc.block() in doc, "run: python -m teapluck.runtime.schemadoc --write docs/log-format.md"


def test_every_message_dataclass_is_documented():
    assert set(messages.OUTPUT_MESSAGES) == {"transition", "detector", "positioner", "attempt", "error"}
    schemadoc.tables()  # raises on a field without a description
