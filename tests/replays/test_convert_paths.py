"""The fast paths of the log -> Rerun conversion agree with the slow ones:
the batch decoder of force/motor messages with ``json``, the protobuf
shortcut for frames with the protobuf library, and the prefetching reader
with the plain walk."""
from __future__ import annotations

import json
import zlib

import numpy as np
import pytest

from teapluck.replays.logs import LogReader
from teapluck.replays.logs.protobuf import compressed_image as _compressed_image
from teapluck.replays.logs.records import crc32 as _crc32
from teapluck.replays.view.bulk import Bulk as _Bulk
from teapluck.replays.view.bulk import _arrow_rows


class _Rec:
    """Stands in for a Rerun stream (``_Columns.send`` is replaced)."""


def test_fast_crc_is_mcaps_crc32():
    """The reader's CRC (ISA-L's when installed) is the one mcap writes: zlib's."""
    rng = np.random.default_rng(3)
    for n in (0, 1, 15, 16, 17, 4095, 1 << 20):
        b = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert _crc32(b) == zlib.crc32(b) and _crc32(memoryview(b)) == zlib.crc32(b)


@pytest.mark.parametrize("size", [0, 5, 127, 128, 300, 200_000])
def test_compressed_image_shortcut_matches_protobuf(size):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    for t_ns in (0, 1, 999_999_999, 3_600_000_000_123, -5):
        msg = CompressedImage(frame_id="camera", data=bytes(range(256)) * (size // 256) + b"x" * (size % 256),
                              format="jpeg")
        msg.timestamp.FromNanoseconds(t_ns)
        got = _compressed_image(msg.SerializeToString())
        if size == 0:  # proto3 leaves an empty data field out: the shortcut declines, protobuf decodes it
            assert got is None
            continue
        fmt, blob, t = got
        assert (fmt, bytes(blob), t) == (msg.format, msg.data, msg.timestamp.ToNanoseconds())


def test_bulk_decoder_matches_json(monkeypatch):
    sent: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
    from teapluck.replays.view import columns as rerun_view

    monkeypatch.setattr(rerun_view.Columns, "send", lambda self, t, dev, v: sent.append((self.entity, t, dev, v)))
    rows = [{"kind": "force", "t_ns": i * 1_000_003 - 7, "device_us": 10 * i - 3, "raw": -i,
             "newtons": v, "seq": i} for i, v in enumerate([0.0, -0.0, 4.02, 3.999999, -1.5, 1e-06, 17, 2.675])]
    force = _Bulk(_Rec(), "force", _no_skip)
    force.extend([json.dumps(r, separators=(",", ":")).encode() for r in rows])
    force.flush()
    (_, t, dev, v), = sent
    assert t.tolist() == [r["t_ns"] for r in rows] and dev.tolist() == [r["device_us"] for r in rows]
    assert [float(x) for x in v] == [float(r["newtons"]) for r in rows]
    assert np.signbit(v[1]) and force.count == len(rows)
    # another field order: same values
    sent.clear()
    odd = _Bulk(_Rec(), "force", _no_skip)
    odd.extend([json.dumps({"newtons": 1.25, "device_us": 5, "raw": 0, "seq": 1, "t_ns": 9, "kind": "force"}).encode()])
    odd.flush()
    assert [(t.tolist(), dev.tolist(), v.tolist()) for _, t, dev, v in sent] == [([9], [5], [1.25])]


def _no_skip(topic, t, why):
    raise AssertionError(f"{topic}: {why}")


def _ndjson(rows) -> bytes:
    return b"\n".join(json.dumps(r, separators=(",", ":")).encode() for r in rows)


def test_arrow_bulk_reader_gives_jsons_values():
    rng = np.random.default_rng(11)
    vals = [*rng.normal(0, 3, 500), *rng.uniform(-1e-7, 1e-7, 100), 0.0, -0.0, 5e-324, 1.7976931348623157e308,
            4.02, 0.1, 2.675, 17, -3]
    rows = [{"kind": "force", "t_ns": (1 << 62) + 7 * i if i % 3 else -1_000 * i, "device_us": 1000 * i, "raw": i,
             "newtons": round(float(v), 6) if i % 2 and isinstance(v, float) else v, "seq": i}
            for i, v in enumerate(vals)]
    t, dev, (v,) = _arrow_rows(_ndjson(rows), "force", len(rows))
    assert t.tolist() == [r["t_ns"] for r in rows] and dev.tolist() == [r["device_us"] for r in rows]
    assert v.tolist() == [float(r["newtons"]) for r in rows] and np.signbit(v[600 + 1])
    # json writes NaN and Infinity (not JSON, never in a log): Arrow declines them, as the reader does
    odd = [{"kind": "force", "t_ns": 1, "device_us": 2, "raw": 0, "seq": 1, "newtons": x}
           for x in (float("nan"), float("inf"), -float("inf"))]
    for row in odd:
        assert _arrow_rows(_ndjson([row]), "force", 1) is None
    motors = [{"kind": "motors", "t_ns": i, "device_us": i, "seq": i,
               "motors": [{"position": 100 * i + k, "moving": True, "stalled": False, "limit": False} for k in range(3)]}
              for i in range(50)]
    t, dev, cols = _arrow_rows(_ndjson(motors), "motors", 50)
    assert [c.tolist() for c in cols] == [[float(100 * i + k) for i in range(50)] for k in range(3)]


@pytest.mark.parametrize("body", [
    {"t_ns": 1, "newtons": 0.5},  # a field missing
    {"t_ns": "1", "device_us": 2, "newtons": 0.5},  # a string
    {"t_ns": 1, "device_us": 2, "motors": [{"position": 1}, {"position": 2}]},  # two motors
    {"t_ns": 1, "device_us": 2, "motors": [{"position": 1}, None, {"position": 3}]},
    {"t_ns": 1, "device_us": 2, "motors": [{"position": 1}, {"moving": True}, {"position": 3}]},
])
def test_arrow_bulk_reader_declines_what_it_cannot_read_exactly(body):
    kind = "motors" if "motors" in body else "force"
    good = {"kind": kind, "seq": 1, "t_ns": 0, "device_us": 0,
            **({"raw": 0, "newtons": 1.0} if kind == "force" else
               {"motors": [{"position": k, "moving": False} for k in range(3)]})}
    assert _arrow_rows(_ndjson([good, body, good]), kind, 3) is None
    assert _arrow_rows(_ndjson([good, good]), kind, 3) is None  # fewer rows than bodies
    pretty = _arrow_rows(json.dumps(good, indent=1).encode(), kind, 1)  # a body across lines: read right
    assert pretty is not None and [pretty[0].tolist(), pretty[1].tolist()] == [[0], [0]]


def test_bulk_decoder_skips_and_reports_what_is_not_a_sample(monkeypatch):
    sent = []
    from teapluck.replays.view import columns as rerun_view

    monkeypatch.setattr(rerun_view.Columns, "send", lambda self, t, dev, v: sent.append((t, dev, v)))
    problems: list[str] = []
    force = _Bulk(_Rec(), "force", lambda topic, t, why: problems.append(f"{topic} {t}: {why}"))
    good = [{"kind": "force", "seq": i, "t_ns": i, "device_us": i, "raw": 0, "newtons": i / 4} for i in range(3)]
    force.extend([_ndjson(good[:1]), b"{not json", _ndjson(good[1:2]), b'{"t_ns": 5}', _ndjson(good[2:])])
    force.flush()
    (t, dev, v), = sent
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
    after = [(m.topic, m.log_time) for m in LogReader(chunky).messages()]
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
    from teapluck.replays.view.columns import Detections as _Detections

    def target(i):
        return {"box": [600 + i, 300, 30, 28], "area": 700, "centroid": [615.0, 314.0],
                "picking_point": [615.5 - i, 330.0], "confidence": 0.93}

    rows = [{"kind": "detections", "t_ns": 5 * i, "frame_index": i, "frame_t_ns": 5 * i - 1,
             "targets": [target(j) for j in range(i % 3)], "seq": 100 + i} for i in range(7)]
    bodies = [json.dumps(r, separators=(",", ":")).encode() for r in rows]
    fast = _Detections._fast(b"\n".join(bodies), [memoryview(b) for b in bodies])
    slow = _Detections._slow(bodies, _no_skip)
    assert fast is not None
    assert fast[:3] == slow[:3] and (fast[3] == slow[3]).all() and (fast[4] == slow[4]).all()
    assert fast[2] == [0, 1, 2, 0, 1, 2, 0] and fast[3].shape == (6, 4)
    # a body the patterns do not fit (no seq, spaces): json reads the chunk instead
    odd = [json.dumps({"kind": "detections", "seq": 1, "t_ns": 3, "frame_index": 0, "frame_t_ns": 3,
                       "targets": [target(0)]}, separators=(", ", ": ")).encode()]
    assert _Detections._fast(b"\n".join(odd), odd) is None
    problems: list[str] = []
    got = _Detections._slow(odd + [b"{broken"], lambda topic, t, why: problems.append(why))
    assert got[:3] == ([3], [1], [1]) and len(problems) == 1
