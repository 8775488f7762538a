"""The fast paths of the log -> Rerun conversion agree with the slow ones:
the batch decoder of force/motor messages with ``json``, the protobuf
shortcut for frames with the protobuf library, and the prefetching reader
with the plain walk."""
from __future__ import annotations

import json
import zlib

import numpy as np
import pytest

from teapluck.replays.logfile import LogReader, _compressed_image, _crc32
from teapluck.replays.rerun_view import _Bulk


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
    from teapluck.replays import rerun_view

    monkeypatch.setattr(rerun_view._Columns, "send", lambda self, t, dev, v: sent.append((self.entity, t, dev, v)))
    rows = [{"kind": "force", "t_ns": i * 1_000_003 - 7, "device_us": 10 * i - 3, "raw": -i,
             "newtons": v, "seq": i} for i, v in enumerate([0.0, -0.0, 4.02, 3.999999, -1.5, 1e-06, 17, 2.675])]
    force = _Bulk(_Rec(), "force")
    force.extend([json.dumps(r, separators=(",", ":")).encode() for r in rows])
    force.flush()
    (_, t, dev, v), = sent
    assert t.tolist() == [r["t_ns"] for r in rows] and dev.tolist() == [r["device_us"] for r in rows]
    assert [float(x) for x in v] == [float(r["newtons"]) for r in rows]
    assert np.signbit(v[1]) and force.count == len(rows)
    # another field order: the regex does not fit, json decodes it
    sent.clear()
    odd = _Bulk(_Rec(), "force")
    odd.extend([json.dumps({"newtons": 1.25, "device_us": 5, "t_ns": 9, "kind": "force"}).encode()])
    odd.flush()
    assert [(t.tolist(), dev.tolist(), v.tolist()) for _, t, dev, v in sent] == [([9], [5], [1.25])]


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


def test_detections_reader_matches_json():
    from teapluck.replays.rerun_view import _Detections

    def target(i):
        return {"box": [600 + i, 300, 30, 28], "area": 700, "centroid": [615.0, 314.0],
                "picking_point": [615.5 - i, 330.0], "confidence": 0.93}

    rows = [{"kind": "detections", "t_ns": 5 * i, "frame_index": i, "frame_t_ns": 5 * i - 1,
             "targets": [target(j) for j in range(i % 3)], "seq": 100 + i} for i in range(7)]
    bodies = [json.dumps(r, separators=(",", ":")).encode() for r in rows]
    fast = _Detections._fast(b"\n".join(bodies), [memoryview(b) for b in bodies])
    slow = _Detections._slow(bodies, [])
    assert fast is not None
    assert fast[:3] == slow[:3] and (fast[3] == slow[3]).all() and (fast[4] == slow[4]).all()
    assert fast[2] == [0, 1, 2, 0, 1, 2, 0] and fast[3].shape == (6, 4)
    # a body the patterns do not fit (no seq, spaces): json reads the chunk instead
    odd = [json.dumps({"frame_t_ns": 3, "targets": [target(0)]}).encode()]
    assert _Detections._fast(b"\n".join(odd), odd) is None
    problems: list[str] = []
    assert _Detections._slow(odd + [b"{broken"], problems)[:3] == ([3], [None], [1]) and len(problems) == 1
