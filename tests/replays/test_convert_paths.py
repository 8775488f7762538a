"""The fast paths of the log -> Rerun conversion agree with the slow ones,
through the classes the converter uses: the batch decoder of force/motor
messages with ``json`` (and its fallback for what Arrow cannot read
exactly), the protobuf shortcut for frames with the protobuf library, the
detections reader with ``json``, the prefetching reader with the plain
walk, and the page-cache drop with no drop."""
from __future__ import annotations

import json

import numpy as np
import pytest

from teapluck.replays.logs import LogReader, decode_image
from teapluck.replays.view import columns
from teapluck.replays.view.bulk import Bulk
from teapluck.replays.view.columns import Detections


class _Rec:
    """Stands in for a Rerun stream (``Columns.send``, the call into Rerun, is replaced)."""


@pytest.fixture
def sent(monkeypatch) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """What the bulk decoders hand to Rerun: ``(entity, t, device_us, values)`` per call."""
    out: list = []
    monkeypatch.setattr(columns.Columns, "send", lambda self, t, dev, v: out.append((self.entity, t, dev, v)))
    return out


def _no_skip(topic, t, why):
    raise AssertionError(f"{topic}: {why}")


def _ndjson(rows) -> bytes:
    return b"\n".join(json.dumps(r, separators=(",", ":")).encode() for r in rows)


@pytest.mark.parametrize("size", [0, 5, 127, 128, 300, 200_000])
def test_frames_decode_as_protobuf_does_without_a_copy(size):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    for t_ns in (0, 1, 999_999_999, 3_600_000_000_123, -5):
        msg = CompressedImage(frame_id="camera", data=bytes(range(256)) * (size // 256) + b"x" * (size % 256),
                              format="jpeg")
        msg.timestamp.FromNanoseconds(t_ns)
        fmt, blob, t = decode_image(msg.SerializeToString(), copy=False)
        assert (fmt, bytes(blob), t) == (msg.format, msg.data, msg.timestamp.ToNanoseconds())
        # the shortcut hands out a view into the message; proto3 leaves an empty data field out,
        # which the shortcut declines and the protobuf library decodes
        assert isinstance(blob, memoryview) == (size > 0)


def test_bulk_decoder_matches_json(sent):
    rows = [{"kind": "force", "t_ns": i * 1_000_003 - 7, "device_us": 10 * i - 3, "raw": -i,
             "newtons": v, "seq": i} for i, v in enumerate([0.0, -0.0, 4.02, 3.999999, -1.5, 1e-06, 17, 2.675])]
    force = Bulk(_Rec(), "force", _no_skip)
    force.extend([json.dumps(r, separators=(",", ":")).encode() for r in rows])
    force.flush()
    (_, t, dev, v), = sent
    assert t.tolist() == [r["t_ns"] for r in rows] and dev.tolist() == [r["device_us"] for r in rows]
    assert [float(x) for x in v] == [float(r["newtons"]) for r in rows]
    assert np.signbit(v[1]) and force.count == len(rows)
    # another field order: same values
    sent.clear()
    odd = Bulk(_Rec(), "force", _no_skip)
    odd.extend([json.dumps({"newtons": 1.25, "device_us": 5, "raw": 0, "seq": 1, "t_ns": 9, "kind": "force"}).encode()])
    odd.flush()
    assert [(t.tolist(), dev.tolist(), v.tolist()) for _, t, dev, v in sent] == [([9], [5], [1.25])]


def test_bulk_decoder_gives_jsons_values(sent):
    rng = np.random.default_rng(11)
    vals = [*rng.normal(0, 3, 500), *rng.uniform(-1e-7, 1e-7, 100), 0.0, -0.0, 5e-324, 1.7976931348623157e308,
            4.02, 0.1, 2.675, 17, -3]
    rows = [{"kind": "force", "t_ns": (1 << 62) + 7 * i if i % 3 else -1_000 * i, "device_us": 1000 * i, "raw": i,
             "newtons": round(float(v), 6) if i % 2 and isinstance(v, float) else v, "seq": i}
            for i, v in enumerate(vals)]
    force = Bulk(_Rec(), "force", _no_skip)
    force.extend([_ndjson([r]) for r in rows])
    force.flush()
    (_, t, dev, v), = sent
    assert t.tolist() == [r["t_ns"] for r in rows] and dev.tolist() == [r["device_us"] for r in rows]
    assert v.tolist() == [float(r["newtons"]) for r in rows] and np.signbit(v[600 + 1])
    sent.clear()
    motors = [{"kind": "motors", "t_ns": i, "device_us": i, "seq": i,
               "motors": [{"position": 100 * i + k, "moving": True, "stalled": False, "limit": False} for k in range(3)]}
              for i in range(50)]
    m = Bulk(_Rec(), "motors", _no_skip)
    m.extend([_ndjson([r]) for r in motors])
    m.flush()
    assert [e for e, *_ in sent] == ["motors/a_switch", "motors/a_pull", "motors/b_switch"]
    assert [c.tolist() for *_, c in sent] == [[float(100 * i + k) for i in range(50)] for k in range(3)]


@pytest.mark.parametrize("body", [
    {"t_ns": 1, "newtons": 0.5},  # a field missing
    {"t_ns": "1", "device_us": 2, "newtons": 0.5},  # a string
    {"t_ns": 1, "device_us": 2, "raw": 0, "newtons": float("nan")},  # json writes NaN; it is not JSON
    {"t_ns": 1, "device_us": 2, "raw": 0, "newtons": float("inf")},
    {"t_ns": 1, "device_us": 2, "motors": [{"position": 1}, {"position": 2}]},  # two motors
    {"t_ns": 1, "device_us": 2, "motors": [{"position": 1}, None, {"position": 3}]},
    {"t_ns": 1, "device_us": 2, "motors": [{"position": 1}, {"moving": True}, {"position": 3}]},
])
def test_a_batch_arrow_cannot_read_exactly_goes_through_json(body, sent):
    """One bad body among good ones: the good samples come through with
    their values, the bad one is skipped and reported, once."""
    kind = "motors" if "motors" in body else "force"
    body = {"kind": kind, "seq": 2, "device_us": 2, **body}
    good = [{"kind": kind, "seq": i, "t_ns": 10 * i, "device_us": i,
             **({"raw": 0, "newtons": i / 2} if kind == "force" else
                {"motors": [{"position": 3 * i + k, "moving": False} for k in range(3)]})} for i in (1, 3)]
    problems: list[str] = []
    b = Bulk(_Rec(), kind, lambda topic, t, why: problems.append(why))
    b.extend([_ndjson([good[0]]), json.dumps(body).encode(), _ndjson([good[1]])])
    b.flush()
    assert b.count == 2 and len(problems) == 1
    assert {e: t.tolist() for e, t, _, _ in sent} == {e: [10, 30] for e, *_ in sent}
    values = [v.tolist() for *_, v in sent]
    assert values == ([[0.5, 1.5]] if kind == "force" else [[3.0, 9.0], [4.0, 10.0], [5.0, 11.0]])


def test_a_body_across_lines_is_read_right(sent):
    good = {"kind": "force", "seq": 1, "t_ns": 4, "device_us": 5, "raw": 0, "newtons": 1.0}
    b = Bulk(_Rec(), "force", _no_skip)
    b.extend([json.dumps(good, indent=1).encode()])
    b.flush()
    (_, t, dev, v), = sent
    assert (t.tolist(), dev.tolist(), v.tolist()) == ([4], [5], [1.0])


def test_bulk_decoder_skips_and_reports_what_is_not_a_sample(sent):
    problems: list[str] = []
    force = Bulk(_Rec(), "force", lambda topic, t, why: problems.append(f"{topic} {t}: {why}"))
    good = [{"kind": "force", "seq": i, "t_ns": i, "device_us": i, "raw": 0, "newtons": i / 4} for i in range(3)]
    force.extend([_ndjson(good[:1]), b"{not json", _ndjson(good[1:2]), b'{"t_ns": 5}', _ndjson(good[2:])])
    force.flush()
    (_, t, dev, v), = sent
    assert t.tolist() == [0, 1, 2] and v.tolist() == [0.0, 0.25, 0.5] and force.count == 3
    assert problems == ["/finger/force None: bad JSON: Expecting property name enclosed in double quotes: "
                        "line 1 column 2 (char 1)", "/finger/force 5: field 'kind' missing"]


def test_prefetching_batches_match_the_plain_walk(chunky):
    def walk(prefetch: bool) -> tuple[list, list, list[tuple[int, int]]]:
        r = LogReader(chunky)
        calls: list[tuple[int, int]] = []
        seen = []
        for b in r.batches(bulk={"/finger/force"}, progress=lambda d, t: calls.append((d, t)), prefetch=prefetch):
            seen += [(m.topic, m.log_time) for m in b.messages]
            seen += [(k, len(v)) for k, v in b.bulk.items()]
        return seen, r.problems, calls

    plain, fast = walk(False), walk(True)
    assert plain == fast and plain[0] and not plain[1]
    assert plain[2][-1][0] == plain[2][-1][1]


def test_the_walk_drops_the_cache_behind_it_and_reads_the_same(chunky, monkeypatch):
    """A log that was not in the page cache leaves it as the walk goes
    (``POSIX_FADV_DONTNEED``, in order, never ahead of the walk); the
    messages are the same as without."""
    from teapluck.replays.logs import pagecache as logfile

    before = [(m.topic, m.log_time) for m in LogReader(chunky).messages()]
    monkeypatch.setattr(logfile, "mostly_uncached", lambda fh: True)
    calls: list[tuple[int, int]] = []
    real = logfile.os.posix_fadvise

    def advise(fd, offset, length, advice):
        calls.append((offset, length))
        assert advice == logfile.os.POSIX_FADV_DONTNEED
        return real(fd, offset, length, advice)

    monkeypatch.setattr(logfile, "DROP_BYTES", 4096)
    monkeypatch.setattr(logfile.os, "posix_fadvise", advise)
    assert [(m.topic, m.log_time) for m in LogReader(chunky).messages()] == before and not calls  # off by default
    after = [(m.topic, m.log_time) for m in LogReader(chunky, drop_cache=True).messages()]
    assert after == before
    assert len(calls) > 3 and calls[0][0] == 0
    assert all(a + n == b for (a, n), (b, _) in zip(calls, calls[1:]))  # back to back, in file order
    assert calls[-1][0] + calls[-1][1] <= chunky.stat().st_size


def test_a_cached_log_is_left_cached_and_an_evicted_one_is_seen(tmp_path, monkeypatch):
    import os

    from teapluck.replays.logs import pagecache as logfile

    monkeypatch.setattr(logfile, "DROP_BYTES", 4096)
    path = tmp_path / "big.bin"
    path.write_bytes(os.urandom(1 << 20))
    with open(path, "rb") as fh:
        assert not logfile.mostly_uncached(fh)  # just written: in the cache
        os.fsync(fh.fileno())
        os.posix_fadvise(fh.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)
        # the answer stays what it was for the rest of the process (a second reader of the
        # same log would otherwise find the first one's probes cached)
        assert not logfile.mostly_uncached(fh)
        if not logfile.probe_uncached(fh, 1 << 20, 32):
            pytest.skip(f"{tmp_path}'s file system keeps files in memory (tmpfs) or reads "
                        "without waiting regardless: nothing to drop")
    with open(os.devnull, "rb") as fh:
        assert not logfile.mostly_uncached(fh)  # too small to matter


def test_detections_reader_matches_json():
    def target(i):
        return {"box": [600 + i, 300, 30, 28], "area": 700, "centroid": [615.0, 314.0],
                "picking_point": [615.5 - i, 330.0], "confidence": 0.93}

    def expected(rows):
        return [(r["seq"], r["frame_t_ns"], [t["box"] for t in r["targets"]], [t["picking_point"] for t in r["targets"]])
                for r in rows if r["targets"]]

    def got(out):
        return [(q, t, b.tolist(), p.tolist()) for q, t, b, p in out]

    rows = [{"kind": "detections", "t_ns": 5 * i, "frame_index": i, "frame_t_ns": 5 * i - 1,
             "targets": [target(j) for j in range(i % 3)], "seq": 100 + i} for i in range(7)]
    compact = [memoryview(json.dumps(r, separators=(",", ":")).encode()) for r in rows]
    spaced = [json.dumps(r, separators=(", ", ": ")).encode() for r in rows]  # not the recorder's form
    for bodies in (compact, spaced):
        d = Detections(_Rec())
        assert got(d.extend(bodies, _no_skip)) == expected(rows)
        assert d.lengths == [len(r["targets"]) for r in rows] and d.t == [r["frame_t_ns"] for r in rows]
    problems: list[str] = []
    d = Detections(_Rec())
    out = d.extend(spaced[1:2] + [b"{broken"], lambda topic, t, why: problems.append(why))
    assert got(out) == expected(rows[1:2]) and len(problems) == 1 and "bad JSON" in problems[0]
