"""The log and the run: a log that cannot be written stops the machine
safely through the core (motors stop, jaws open) and says so; two runs
never share one log file."""
from __future__ import annotations

import errno
from pathlib import Path

import pytest

from simhelpers import small_config
from teapluck.replays.logs import LogReader
from teapluck.runtime import recorder as recorder_mod
from teapluck.runtime.cli import main as run_main
from teapluck.runtime.live_view import TeeRecorder
from teapluck.runtime.recorder import LogWriteError, McapRecorder, MemoryRecorder, Recorder, RecorderError
from teapluck.runtime.run import run_sim


class _FillingDisk:
    """A log file on a disk that fills up after ``room`` bytes: the write
    that does not fit raises ``ENOSPC`` (what fits of it is written)."""

    def __init__(self, path: Path, room: int) -> None:
        self.fh = open(path, "wb")
        self.room = room
        self.failures = 0

    def write(self, b) -> int:
        b = bytes(b)
        if len(b) > self.room:
            self.fh.write(b[:self.room])
            self.room = 0
            self.failures += 1
            raise OSError(errno.ENOSPC, "No space left on device")
        self.room -= len(b)
        return self.fh.write(b)

    def tell(self) -> int:
        return self.fh.tell()

    def flush(self) -> None:
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


def test_a_full_disk_stops_the_machine_safely_and_says_so(tmp_path, monkeypatch):
    path = tmp_path / "full.mcap"
    disks: list[_FillingDisk] = []
    monkeypatch.setattr(recorder_mod, "open_log_file",
                        lambda p, overwrite: disks.append(_FillingDisk(p, 300_000)) or disks[-1])
    monkeypatch.setitem(McapRecorder.__init__.__kwdefaults__, "chunk_size", 32 << 10)  # small chunks
    mems: list[MemoryRecorder] = []  # the run's inputs and outputs, kept while the real recorder writes

    def keep(r: Recorder) -> Recorder:
        mems.append(MemoryRecorder(keep_inputs=True))
        return TeeRecorder(mems[-1], r)

    cfg = small_config(run={"plucks": 20})
    with pytest.raises(LogWriteError, match="log write failed: no space left on device") as info:
        run_sim(cfg, path, recorder_wrap=keep)
    assert info.value.__cause__ is None and info.value.__context__ is None  # one error, not a chain
    mem = mems[0]
    stops = [ev for _, ev in mem.inputs if ev.kind == "stop"]
    assert [s.reason for s in stops] == ["log write failed: no space left on device"]
    outs = mem.outputs
    last = [d for k, d in outs if k == "transition"][-1]
    assert last["dest"] == "stopped" and "log write failed" in last["why"]
    attempts = [d for k, d in outs if k == "attempt"]
    assert len(attempts) < 20, "the run stopped instead of plucking on unlogged"
    if last["source"] not in ("idle", "cycle_detect"):  # stopped mid-pluck: e-stop, motors stop, jaws open
        assert "estop" in [d["name"] for k, d in outs if k == "command" and d["seq"] == last["seq"]]
    assert disks[0].failures >= 1
    # what was written before the disk filled is readable
    r = LogReader(path)
    msgs = list(r.messages())
    assert len(msgs) > 100 and any("truncated" in p for p in r.problems)
    assert r.metadata["mode"] == "sim"


def test_dev_full_is_a_one_line_error_and_a_non_zero_exit(capsys):
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full on this system")
    code = run_main(["--sim", "--plucks", "2", "--quiet", "--log", "/dev/full"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.startswith("teapluck-run: log write failed: no space left on device")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_second_run_on_one_log_path_is_refused_and_the_first_log_kept(tmp_path, capsys):
    log = tmp_path / "run.mcap"
    assert run_main(["--sim", "--plucks", "1", "--quiet", "--log", str(log)]) == 0
    before = log.read_bytes()
    assert run_main(["--sim", "--plucks", "2", "--quiet", "--log", str(log)]) == 2
    assert "exists" in capsys.readouterr().err and log.read_bytes() == before
    assert run_main(["--sim", "--plucks", "2", "--quiet", "--overwrite", "--log", str(log)]) == 0
    assert log.read_bytes() != before


def test_two_runs_started_on_one_path_at_once_never_share_the_file(tmp_path):
    log = tmp_path / "run.mcap"
    a = McapRecorder(log, {"config": {}}, threaded=False, overwrite=False)
    with pytest.raises(RecorderError, match="exists"):
        McapRecorder(log, {"config": {}}, threaded=False, overwrite=False)
    b = McapRecorder(log, {"config": {}, "mode": "sim"}, threaded=False, overwrite=True)  # replaces: A keeps its own file
    a.close()
    b.close()
    assert LogReader(log).read_metadata()["mode"] == "sim"
