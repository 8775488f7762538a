"""Bad logs: not MCAP, truncated, a corrupted chunk, a damaged record length,
a newer log-format version. Clear message, what is readable is used, and a
non-zero exit when something was lost or skipped."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from teapluck.replays.check import check_log
from teapluck.replays.cli import main as replay_main
from teapluck.replays.logs import LogReader
from teapluck.replays.summary import summarize_log
from teapluck.vocab.errors import LogError


def _chunks(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def _corrupt_chunk(src: Path, dst: Path, which: int, at: float = 0.5, header: bool = False) -> object:
    chunks = _chunks(src)
    c = chunks[which]
    data = bytearray(src.read_bytes())
    if header:  # the record's length prefix
        pos = c.chunk_start_offset + 1
        data[pos + 6] ^= 0x5A
    else:
        pos = c.chunk_start_offset + int(c.chunk_length * at)
        for i in range(8):
            data[pos + i] ^= 0xFF
    dst.write_bytes(bytes(data))
    return c


def _count(path: Path) -> tuple[int, LogReader]:
    r = LogReader(path)
    return sum(1 for _ in r.messages()), r


def test_not_mcap_and_missing(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, not a log")
    for mode in ([], ["--check"], ["--summary"], ["--save", str(tmp_path / "o.rrd")]):
        assert replay_main(mode + [str(junk)]) == 2
        assert "not an MCAP file" in capsys.readouterr().err
    assert replay_main(["--summary", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(LogError, match="directory"):
        LogReader(tmp_path)


def test_corrupted_chunk_is_skipped_and_reading_continues(chunky, tmp_path, capsys):
    assert len(_chunks(chunky)) >= 5
    total, _ = _count(chunky)
    bad = tmp_path / "flip.mcap"
    c = _corrupt_chunk(chunky, bad, 2)
    n, r = _count(bad)
    assert r.problems and "damaged chunk" in r.problems[0]
    assert r.lost > 0 and n + r.lost == total  # every other message comes back; the lost ones are counted
    assert any(m.log_time > c.message_end_time for m in LogReader(bad).messages()), "reading continued"
    # every mode says so and exits non-zero
    assert replay_main(["--summary", str(bad)]) == 1
    assert "damaged chunk" in capsys.readouterr().err
    assert replay_main(["--save", str(tmp_path / "f.rrd"), "--quiet", str(bad)]) == 1
    assert "damaged chunk" in capsys.readouterr().err
    assert replay_main(["--check", str(bad)]) == 1
    err = capsys.readouterr()
    assert "damaged chunk" in err.err


def test_damaged_record_length_resyncs_to_next_chunk(chunky, tmp_path):
    total, _ = _count(chunky)
    bad = tmp_path / "len.mcap"
    _corrupt_chunk(chunky, bad, 2, header=True)
    n, r = _count(bad)
    assert any("damaged record" in p and "next chunk" in p for p in r.problems), r.problems
    assert 0 < n < total


def test_first_chunk_damaged_channels_come_from_the_summary(chunky, tmp_path):
    bad = tmp_path / "first.mcap"
    _corrupt_chunk(chunky, bad, 0)
    n, r = _count(bad)
    assert n > 0 and r.problems  # channel definitions were in the damaged chunk


def test_truncated_inside_a_chunk_recovers_its_prefix(chunky, tmp_path, capsys, logs):
    chunks = _chunks(chunky)
    last = chunks[len(chunks) // 2]
    data = chunky.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: last.chunk_start_offset + last.chunk_length // 2])
    before = sum(1 for m in LogReader(chunky).messages() if m.log_time < last.message_start_time)
    n, r = _count(cut)
    assert n >= before > 0  # the intact chunks come back
    assert "truncated" in r.problems[0]
    assert replay_main(["--check", str(cut)]) == 1
    assert "truncated" in capsys.readouterr().err
    # a big chunk (a live run's are ~1 MB) cut in the middle: its intact zstd blocks are read
    # (rechunked: the recorder closes a chunk every wall-clock second, so on a loaded machine
    # the fresh log's own chunks are small, one zstd block each)
    from simhelpers import rewrite_log

    png = tmp_path / "png_big_chunks.mcap"
    rewrite_log(logs / "sim_png.mcap", png, None, 1 << 20)
    (only,) = _chunks(png)[:1]
    big = tmp_path / "bigcut.mcap"
    big.write_bytes(png.read_bytes()[: only.chunk_start_offset + only.chunk_length * 3 // 4])
    n, r = _count(big)
    assert n > 1000 and "truncated" in r.problems[0]


def test_truncated_in_header_area(tmp_path, logs):
    BASIC = logs / "sim_basic.mcap"
    cut = tmp_path / "tiny.mcap"
    cut.write_bytes(BASIC.read_bytes()[:40])
    n, r = _count(cut)
    assert n == 0 and "truncated" in r.problems[-1]
    assert replay_main(["--summary", str(cut)]) == 1


def _with_version(src: Path, dst: Path, version: int, extra_config: dict | None = None) -> None:
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fi, open(dst, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo)
        w.start(profile="", library=f"teapluck log-format {version}")
        for md in r.iter_metadata():
            meta = dict(md.metadata)
            if md.name == "teapluck":
                meta["log_format_version"] = str(version)
                cfg = json.loads(meta["config"])
                for sec, kv in (extra_config or {}).items():
                    cfg.setdefault(sec, {}).update(kv)
                meta["config"] = json.dumps(cfg)
            w.add_metadata(md.name, meta)
        chans: dict[int, int] = {}
        schemas: dict[int, int] = {}
        for schema, ch, msg in r.iter_messages(log_time_order=False):
            if ch.id not in chans:
                sid = 0
                if schema is not None:
                    schemas.setdefault(schema.id, w.register_schema(schema.name, schema.encoding, schema.data))
                    sid = schemas[schema.id]
                chans[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid)
            w.add_message(chans[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        extra = w.register_channel("/future/thing", "json", 0)
        w.add_message(extra, 1, b'{"x": 1}', 1)
        w.finish()


def test_newer_format_version_is_read_with_a_warning(tmp_path, capsys, logs):
    BASIC = logs / "sim_basic.mcap"
    new = tmp_path / "v99.mcap"
    _with_version(BASIC, new, 99, {"control": {"future_knob": 1.5}})
    r = check_log(new)
    assert r.ok and r.status == "LOST DATA"  # the machine's part replays; the rest is reported
    text = "\n".join(r.problems)
    assert "log-format version 99" in text and "future_knob" in text and "/future/thing" in text
    assert replay_main(["--check", str(new)]) == 1
    assert "version 99" in capsys.readouterr().err
    s = summarize_log(new)
    assert s.attempts == 2 and s.problems
    assert replay_main(["--save", str(tmp_path / "v.rrd"), "--quiet", str(new)]) == 1


def test_crc_mismatch_is_caught_by_every_walk(chunky, tmp_path):
    """A chunk whose records are intact but whose stored CRC is wrong: the
    plain walk and the batched walk (the whole walk on a prefetch thread)
    both drop exactly that chunk and say so."""
    import struct

    total, _ = _count(chunky)
    c = _chunks(chunky)[2]
    data = bytearray(chunky.read_bytes())
    crc_at = c.chunk_start_offset + 9 + 8 + 8 + 8  # opcode, length, start time, end time, uncompressed size
    (crc,) = struct.unpack_from("<I", data, crc_at)
    struct.pack_into("<I", data, crc_at, crc ^ 0x1)
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    n, r = _count(bad)
    assert any("CRC mismatch" in p for p in r.problems) and r.lost > 0 and n + r.lost == total
    for prefetch in (False, True):
        rb = LogReader(bad)
        got = sum(len(b.messages) + sum(len(v) for v in b.bulk.values())
                  for b in rb.batches(bulk={"/finger/force"}, prefetch=prefetch))
        assert (got, rb.lost, rb.problems) == (n, r.lost, r.problems)


def test_undecodable_force_and_motor_messages_are_skipped_and_reported(logs, tmp_path, capsys):
    """Valid JSON that is not a force sample (a field missing, a string for a
    number) or a motor status (two motors): the .rrd gets every other sample,
    the problem is named with its topic, and the exit status says so."""
    from simhelpers import rewrite_log

    seen = {"/finger/force": 0, "/finger/motors": 0}

    def edit(topic, obj):
        if topic in seen:
            seen[topic] += 1
            k = seen[topic]
            if topic == "/finger/force" and k == 50:
                del obj["device_us"]
            elif topic == "/finger/force" and k == 60:
                obj["newtons"] = "x"
            elif topic == "/finger/motors" and k == 7:
                obj["motors"] = obj["motors"][:2]
        return obj

    bad = tmp_path / "bad_bodies.mcap"
    rewrite_log(logs / "sim_basic.mcap", bad, edit)
    assert replay_main(["--save", str(tmp_path / "b.rrd"), "--progress", "never", str(bad)]) == 1
    err = capsys.readouterr().err
    assert ("bad message on /finger/force at t=0.050000 s skipped: field 'device_us' missing "
            "(2 bad messages on this topic in all)") in err
    assert "bad message on /finger/motors at t=0.060000 s skipped: field 'motors' has 2 items, not 3\n" in err
    assert err.count("/finger/force") == 1, "a topic is named once"
    assert (tmp_path / "b.rrd").stat().st_size > 0
    assert replay_main(["--what-if", "control.clamp_force_n=3.5", str(bad)]) == 1
    err = capsys.readouterr().err  # message by message, from the reader
    assert ("bad message on /finger/force at t=0.050000 s skipped: field 'device_us' missing "
            "(2 bad messages on this topic in all)") in err


@pytest.mark.parametrize("topic,field", [("/machine/transition", "dest"), ("/machine/transition", "t_ns"),
                                         ("/finger/command", "name"), ("/core/input", "kind")])
def test_a_message_without_a_field_its_readers_need_is_skipped_and_named(logs, tmp_path, capsys, topic, field):
    """Every tool reads it the same way: a warning naming the topic, the time
    and the field, exit status 1 -- never a KeyError from inside."""
    from simhelpers import rewrite_log

    seen = [0]

    def edit(t, obj):
        if t == topic:
            seen[0] += 1
            if seen[0] == 2:
                obj.pop(field)
        return obj

    bad = tmp_path / "field.mcap"
    rewrite_log(logs / "sim_basic.mcap", bad, edit)
    runs = [["--save", str(tmp_path / "f.rrd"), "--quiet"], ["--check"]]
    if topic == "/machine/transition":  # what-if reads transitions, not commands or other inputs
        runs += [["--what-if", "control.clamp_force_n=3.5"], ["--summary"]]
    for args in runs:
        assert replay_main([*args, str(bad)]) == 1, args
        err = capsys.readouterr().err
        assert f"bad message on {topic} at t=" in err and f"field {field!r} missing" in err, args
