"""Training the learned model: a smoke run where the [train] extra is
installed (skipped with a line saying so elsewhere), and the missing-extra
message."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from teapluck.vision.cli import main as vision_main


def test_train_without_the_extra_says_what_to_install(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    import teapluck.vision.learned.cli_train as ct
    monkeypatch.setattr(ct, "missing_extra", lambda: "torch")
    assert vision_main(["train", str(tmp_path), "--out", str(tmp_path / "m.onnx"), "--seed", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'teapluck[train]'" in err and "torch" in err


def test_budget_over_the_maximum_is_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as e:
        vision_main(["train", str(tmp_path), "--out", str(tmp_path / "m.onnx"), "--seed", "0", "--budget-min", "61"])
    assert e.value.code == 2


@pytest.mark.slow
def test_training_smoke_run_exports_a_working_model(tea_shoot: Path, tmp_path: Path) -> None:
    from teapluck.vision.learned.cli_train import missing_extra
    gone = missing_extra()
    if gone is not None:
        pytest.skip(f"the [train] extra is not installed ({gone} missing): pip install 'teapluck[train]'")
    from teapluck.vision.learned.model import LearnedModel
    from teapluck.vision.stage import VisionStage
    from teapluck.vision.dataset import load_dataset, read_image

    out, rep = tmp_path / "m.onnx", tmp_path / "r.json"
    args = ["train", str(tea_shoot), "--out", str(out), "--seed", "3", "--steps", "3", "--max-tiles", "2",
            "--batch", "2", "--crop", "128", "--threads", "1", "--report", str(rep)]
    assert vision_main(args) == 0
    r = json.loads(rep.read_text())
    assert r["meta"]["steps"] == 3 and r["meta"]["seed"] == 3 and len(r["history"]) >= 1
    assert set(r["seconds"]) == {"data", "forward", "backward", "validation", "export", "tuning"}
    assert r["meta"]["post_tuned_on_tiles"] == 2
    m = LearnedModel.from_file(out)
    img = read_image(load_dataset(tea_shoot).items[0].image_path)
    an = VisionStage(m).analyse(img)
    assert an.labels.shape == img.shape[:2]
    # seeded: the same run gives the same weights
    out2 = tmp_path / "m2.onnx"
    assert vision_main(args[:3] + [str(out2)] + args[4:]) == 0
    assert out.read_bytes() == out2.read_bytes()
