"""Split logs (``run.split_s``): the parts are one run. ``--check`` on any
part replays the whole run from its first part, so every part passes; a
difference in a later part is found from the first; a missing first part
is a clear error."""
from __future__ import annotations

import json
import shutil

import pytest
from logmutate import mutate
from simhelpers import small_config

from teapluck.replays.check import check_log
from teapluck.replays.cli import main as replay_main
from teapluck.runtime.run import run_sim
from teapluck.vocab.errors import LogError


@pytest.fixture(scope="module")
def split_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("split")
    run_sim(small_config(run={"plucks": 3, "split_s": 2.0}), folder / "run.mcap")
    parts = sorted(folder.glob("run*.mcap"))
    assert len(parts) >= 3, parts
    return folder, parts


def test_every_part_passes_check(split_run, capsys):
    folder, parts = split_run
    for p in parts:
        r = check_log(p)
        assert r.passed, (p.name, r.divergence and r.divergence.describe(), r.problems)
        assert r.attempts == 3 and len(r.parts) == len(parts)
    assert replay_main(["--check", str(folder)]) == 0
    out = capsys.readouterr().out
    assert out.count(" OK ") >= len(parts) and "checked as one run" in out


def test_a_difference_in_a_later_part_is_found(split_run, tmp_path):
    folder, parts = split_run
    for p in parts:
        shutil.copy(p, tmp_path / p.name)
    from teapluck.replays.logs import LogReader

    later = next(p for p in reversed(parts[1:])
                 if any("speed" in m.data for m in LogReader(p).messages({"/finger/command"})))
    last = tmp_path / later.name
    done = [False]

    def edit(topic, body):
        if topic == "/finger/command" and not done[0]:
            d = json.loads(body)
            if "speed" in d:
                done[0] = True
                return json.dumps({**d, "speed": d["speed"] + 1}).encode()
        return body
    mutate(later, last, edit)
    assert done[0]
    r = check_log(tmp_path / "run.mcap")
    assert not r.ok and "speed" in r.divergence.what


def test_a_part_without_its_first_part_is_a_clear_error(split_run, tmp_path, capsys):
    _, parts = split_run
    lone = tmp_path / parts[1].name
    shutil.copy(parts[1], lone)
    with pytest.raises(LogError, match="which is missing"):
        check_log(lone)
    assert replay_main(["--check", str(lone)]) == 2
    assert "first" in capsys.readouterr().err
