"""Malformed payloads: every decoded message is validated against its
channel's schema before use. A bad one is skipped, counted per topic and
named once; every replay mode ends with that warning and exit status 1,
never a traceback."""
from __future__ import annotations

import json

import pytest

from logmutate import mutate, on_first
from teapluck.replays.cli import main as replay_main


def _empty_image(topic, body):
    if topic != "/camera/image":
        return body
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    m = CompressedImage()
    m.ParseFromString(body)
    m.data = b""
    return m.SerializeToString()


def _deep(topic, body, seen=[0]):
    if topic != "/finger/force":
        return body
    seen[0] += 1
    return b"[" * 200_000 + b"]" * 200_000 if seen[0] % 1000 == 1 else body  # a few: 400 kB each


def _control_int(meta):
    cfg = json.loads(meta["config"])
    cfg["control"] = 5
    return {**meta, "config": json.dumps(cfg)}


def _box(d):
    d["targets"][0]["box"] = [1]


def _force_text(new):
    def change(d):
        return json.dumps(d, separators=(",", ":")).replace(f'"newtons":{json.dumps(d["newtons"])}',
                                                            f'"newtons":{new}').encode()
    return change


CASES = {  # name: (mutate's keyword arguments, what the warning names)
    "empty image": (dict(edit=_empty_image), "/camera/image"),
    "1-element box": (dict(edit=on_first("/vision/detections", _box, lambda d: d["targets"])), "targets[0].box"),
    "t_ns 2^70": (dict(edit=on_first("/finger/force", lambda d: d.update(t_ns=2 ** 70))), "t_ns"),
    "device_us -1e30": (dict(edit=on_first("/finger/force", lambda d: d.update(device_us=-1e30))), "device_us"),
    "[control] an int": (dict(metadata=_control_int), "[control]"),
    "200k-deep JSON": (dict(edit=_deep), "nested too deeply"),
    "/run/summary an array": (dict(edit=on_first("/run/summary", lambda d: [1, 2])), "/run/summary"),
    "cbor channel": (dict(encodings={"/finger/force": "cbor"}), "'cbor'"),
    "2 motors": (dict(edit=on_first("/finger/motors", lambda d: d.update(motors=d["motors"][:2]))), "motors"),
    "position far": (dict(edit=on_first("/finger/motors", lambda d: d["motors"][0].update(position="far"))),
                     "motors[0].position"),
    "x_mm here": (dict(edit=on_first("/core/input", lambda d: d.update(x_mm="here"), lambda d: d["kind"] == "arrived")),
                  "x_mm"),
    "int 10^400": (dict(edit=on_first("/finger/force", lambda d: d.update(raw=10 ** 400))), "raw"),
    "float 1e400": (dict(edit=on_first("/finger/force", _force_text("1e400"))), "newtons"),
    "NaN": (dict(edit=on_first("/finger/force", _force_text("NaN"))), "NaN"),
}
MODES = {"--check": ["--check"], "--summary": ["--summary"]}
# --summary reads only attempts, transitions and the summary (and the metadata)
SUMMARY_READS = ("/run/summary", "[control]")


@pytest.fixture(scope="module")
def hostile(logs, tmp_path_factory):
    folder = tmp_path_factory.mktemp("hostile")
    return {name: mutate(logs / "sim_basic.mcap", folder / f"case{i}.mcap", **kw)
            for i, (name, (kw, _)) in enumerate(CASES.items())}


def _warnings(err: str, path) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith((f"{path}: warning", "teapluck-replay:"))]


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_payload_is_skipped_counted_and_named_once(hostile, capsys, case, mode):
    code = replay_main([*MODES[mode], str(hostile[case])])
    out, err = capsys.readouterr()
    named = CASES[case][1]
    if mode == "--summary" and not any(n in named for n in SUMMARY_READS):
        assert code == 0, err  # the bad message is on a channel the summary does not read
        return
    assert code == (2 if mode == "--check" and case == "[control] an int" else 1), (out, err)
    assert "Traceback" not in err and named in err, err
    assert len(_warnings(err, hostile[case])) == 1, err  # one line, however many messages were bad


def test_save_skips_every_bad_payload(hostile, tmp_path, capsys):
    """All the cases into one recording (one Rerun start): each log's
    problem is named once, the rest of every log is converted."""
    out_rrd = tmp_path / "all.rrd"
    code = replay_main(["--save", str(out_rrd), "--progress", "never", *map(str, hostile.values())])
    out, err = capsys.readouterr()
    assert code == 1 and "Traceback" not in err
    for case, path in hostile.items():
        lines = _warnings(err, path)
        assert len(lines) == 1 and CASES[case][1] in lines[0], (case, err)
        assert f"{path}: " in out  # converted: the per-log line
    assert out_rrd.stat().st_size > 0
