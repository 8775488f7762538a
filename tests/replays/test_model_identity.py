"""The vision model's identity: recorded in every run's log, checked by --check."""
from __future__ import annotations

import hashlib

import pytest

from simhelpers import small_config
from teapluck.replays.check import ModelChanged, check_log
from teapluck.replays.cli import main as replay_main
from teapluck.replays.logs import LogReader
from teapluck.runtime.config import VisionConfig
from teapluck.runtime.run import run_sim
from teapluck.vision.model import LinearModel, save_model
from teapluck.vision.segment import LinearColorRule
from teapluck.vision.stage import VisionStage, identity_of


def test_linear_identity_is_its_parameters():
    a = VisionStage.from_config(VisionConfig()).identity
    assert a == identity_of(VisionConfig())
    assert a["kind"] == "linear" and "t=90.3" in a["name"] and len(a["sha256"]) == 64
    assert identity_of(VisionConfig(t=80.0))["sha256"] != a["sha256"]
    assert identity_of(VisionConfig(min_area=99))["sha256"] == a["sha256"]  # detection, not the model


def test_file_identity_is_the_sha256_of_its_bytes(tmp_path):
    f = tmp_path / "rule.npz"
    save_model(LinearModel(LinearColorRule(0.7, 0.4, -1.1, 85.0)), f)
    ident = VisionStage.from_config(VisionConfig(model="file", model_file=str(f))).identity
    assert ident == {"kind": "linear", "name": "rule.npz", "sha256": hashlib.sha256(f.read_bytes()).hexdigest()}


def test_a_model_that_names_itself_is_taken_at_its_word():
    class Named:  # as the learned model is: it knows its file's name and digest
        name, sha256, kind = "learned-v1", "ab" * 32, "learned"

    assert VisionStage(Named()).identity == {"kind": "learned", "name": "learned-v1", "sha256": "ab" * 32}


def _file_run(tmp_path, rule: LinearColorRule):
    f = tmp_path / "rule.npz"
    save_model(LinearModel(rule), f)
    log = tmp_path / "run.mcap"
    cfg = small_config(run={"plucks": 1}, vision={"model": "file", "model_file": str(f)})
    run_sim(cfg, log)
    return f, log


def test_log_records_the_model_and_check_accepts_the_same(tmp_path):
    f, log = _file_run(tmp_path, LinearColorRule())
    meta = LogReader(log).read_metadata()
    assert meta["vision_model"] == {"kind": "linear", "name": "rule.npz",
                                    "sha256": hashlib.sha256(f.read_bytes()).hexdigest()}
    assert check_log(log).passed


def test_check_refuses_a_changed_model_unless_asked(tmp_path, capsys):
    f, log = _file_run(tmp_path, LinearColorRule())
    old = hashlib.sha256(f.read_bytes()).hexdigest()
    save_model(LinearModel(LinearColorRule(0.7, 0.4, -1.1, 85.0)), f)  # the file changed since the run
    new = hashlib.sha256(f.read_bytes()).hexdigest()
    with pytest.raises(ModelChanged):
        check_log(log)
    assert replay_main(["--check", str(log)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and old[:12] in err[0] and new[:12] in err[0] and "--allow-model-change" in err[0]
    assert replay_main(["--check", "--allow-model-change", str(log)]) == 0


def test_check_refuses_a_model_file_that_is_gone(tmp_path, capsys):
    f, log = _file_run(tmp_path, LinearColorRule())
    f.unlink()
    assert replay_main(["--check", str(log)]) != 0
    err = capsys.readouterr().err
    assert "cannot be rebuilt here" in err and "rule.npz" in err
    assert replay_main(["--check", "--allow-model-change", str(log)]) == 0


def test_allow_model_change_goes_with_check(tmp_path, capsys):
    f, log = _file_run(tmp_path, LinearColorRule())
    assert replay_main(["--summary", "--allow-model-change", str(log)]) == 2
    assert "goes with --check" in capsys.readouterr().err
