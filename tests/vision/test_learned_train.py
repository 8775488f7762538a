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


@pytest.mark.parametrize("zoom", ["2,3", "0.5", "a,b", "0.05,1.5"])
def test_a_zoom_range_that_is_not_lo_1_hi_is_refused_in_one_line(tmp_path: Path, zoom: str,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        vision_main(["train", str(tmp_path), "--out", str(tmp_path / "m.onnx"), "--seed", "0", "--zoom", zoom])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert e.value.code == 2 and "--zoom" in err and repr(zoom) in err
    assert not (tmp_path / "m.onnx").exists()


def test_the_zoom_range_sets_the_size_of_the_training_shoots() -> None:
    import numpy as np

    from teapluck.vision.learned.data import Augment, Tile, parse_zoom, sample
    assert parse_zoom("0.4,2.5") == (0.4, 2.5)
    lab = np.zeros((400, 400), np.int16)
    lab[180:220, 180:220] = 1  # one 40 x 40 shoot in the middle
    tile = Tile("t", "g", np.full((400, 400, 3), 128, np.uint8), lab, [])
    for z in (0.5, 2.0):
        areas = [sample(tile, np.random.default_rng(k), 1.0, 384, Augment(zoom=(z, z)))[1].sum() for k in range(8)]
        whole = (40 * z / 2) ** 2  # the targets are at half the crop's resolution; a crop may cut the shoot
        assert max(areas) == pytest.approx(whole, rel=0.1) and all(a <= 1.1 * whole for a in areas)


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
            "--batch", "2", "--crop", "128", "--threads", "1", "--zoom", "0.5,2", "--report", str(rep)]
    assert vision_main(args) == 0
    r = json.loads(rep.read_text())
    assert r["meta"]["steps"] == 3 and r["meta"]["seed"] == 3 and len(r["history"]) >= 1
    assert set(r["seconds"]) == {"data", "forward", "backward", "validation", "export", "tuning"}
    assert r["meta"]["post_tuned_on_tiles"] == 2 and r["meta"]["seed_map"] == "centre"  # the default
    assert r["meta"]["zoom"] == [0.5, 2.0] and r["meta"]["precision"] == "fp32"
    m = LearnedModel.from_file(out)
    img = read_image(load_dataset(tea_shoot).items[0].image_path)
    an = VisionStage(m).analyse(img)
    assert an.labels.shape == img.shape[:2]
    # seeded: the same run gives the same weights
    out2 = tmp_path / "m2.onnx"
    assert vision_main(args[:3] + [str(out2)] + args[4:]) == 0
    assert out.read_bytes() == out2.read_bytes()


def test_a_training_sample_is_colour_normalised_like_the_run_time_input() -> None:
    import numpy as np

    from teapluck.vision.learned.data import Augment, Tile, sample
    rng = np.random.default_rng(5)
    bgr = np.stack([rng.integers(10, 90, (200, 200)), rng.integers(60, 160, (200, 200)),
                    rng.integers(120, 240, (200, 200))], axis=2).astype(np.uint8)
    lab = np.zeros((200, 200), np.int16)
    lab[80:120, 90:110] = 1
    tile = Tile("t", "g", bgr, lab, [])
    for aug in (None, Augment(zoom=(1.0, 1.0))):  # the crop lies inside the tile: no padding
        x, fg, _, _ = sample(tile, rng, 1.0, 128, aug, "median")
        assert np.allclose(np.median(x.reshape(3, -1), axis=1), 0.5, atol=0.02)  # 8-bit medians, times the gain
    x, _, _, _ = sample(tile, np.random.default_rng(0), 1.0, 128, None)
    assert x.max() <= 1.0 and abs(float(np.median(x[2])) - 0.5) > 0.1  # no normalisation asked: plain 0..1


def test_instance_weights_make_each_shoot_count_alike() -> None:
    import numpy as np

    from teapluck.vision.learned.data import WEIGHT_CLIP, Augment, Tile, ref_area, sample
    lab = np.zeros((256, 256), np.int16)
    lab[20:36, 20:36] = 1  # 256 px
    lab[100:164, 100:164] = 2  # 4,096 px
    lab[200:202, 200:202] = 3  # 4 px: its weight is clipped
    tile = Tile("t", "g", np.full((256, 256, 3), 128, np.uint8), lab, [])
    assert list(tile.areas) == [256 * 256 - 256 - 4096 - 4, 256, 4096, 4]
    assert ref_area([tile], 1.0) == 256 / 4  # the median shoot, at the targets' half resolution
    rng = np.random.default_rng(1)
    for aug in (None, Augment(zoom=(1.0, 1.0))):  # rotations and flips move the weights with the labels
        _, fg, _, w = sample(tile, rng, 1.0, 256, aug, "", ref_px=64.0)
        assert w[fg == 0].min() == w[fg == 0].max() == 1.0
        vals = sorted({round(float(v), 4) for v in w[fg > 0]})
        assert vals == [0.25, 1.0, WEIGHT_CLIP[1]]  # 4,096 px -> 64/1024; 256 px -> 1; 4 px -> 64/1 clipped
        big = w[fg > 0] == 0.25
        assert big.sum() == 32 * 32  # the large shoot's pixels at half resolution
    _, _, _, ones = sample(tile, rng, 1.0, 256, None)
    assert (ones == 1).all()


def test_unit_weights_are_the_plain_pixel_loss() -> None:
    torch = pytest.importorskip("torch", reason="the [train] extra (torch) is not installed")
    from teapluck.vision.learned.train import _loss
    g = torch.Generator().manual_seed(0)
    out = torch.randn(2, 2, 16, 16, generator=g)
    fg = (torch.rand(2, 16, 16, generator=g) > 0.6).float()
    dt = torch.rand(2, 16, 16, generator=g) * fg
    plain = _loss(torch, out, fg, dt)
    assert torch.equal(plain, _loss(torch, out, fg, dt, torch.ones_like(fg)))
    heavy = _loss(torch, out, fg, dt, 1 + 3 * fg)
    assert float(heavy) != float(plain)


def test_frozen_blocks_keep_their_weights_and_statistics() -> None:
    torch = pytest.importorskip("torch", reason="the [train] extra (torch) is not installed")
    from teapluck.vision.learned.net import ShootNet
    from teapluck.vision.learned.train import _loss
    torch.manual_seed(0)
    net = ShootNet(pretrained=False)
    net.freeze(2)
    net.train()
    frozen = {k: v.clone() for k, v in net.state_dict().items() if k.startswith(("stem.", "blocks.0.", "blocks.1."))}
    live = {k: v.clone() for k, v in net.state_dict().items() if k.startswith("blocks.2.")}
    opt = torch.optim.AdamW([p for p in net.parameters() if p.requires_grad], lr=1e-2)
    x = torch.rand(2, 3, 64, 64)
    loss = _loss(torch, net(x), (torch.rand(2, 32, 32) > 0.7).float(), torch.rand(2, 32, 32))
    loss.backward()
    opt.step()
    after = net.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in frozen.items())  # weights and BN running stats
    assert any(not torch.equal(v, after[k]) for k, v in live.items())
    assert not net.stem.training and net.blocks[2].training


def test_each_architecture_gives_half_resolution_maps_and_the_cli_knows_them_all() -> None:
    torch = pytest.importorskip("torch", reason="the [train] extra (torch) is not installed")
    from teapluck.vision.learned.cli_train import ARCH_CHOICES
    from teapluck.vision.learned.net import ARCHS, ShootNet
    assert set(ARCH_CHOICES) == set(ARCHS)
    sizes = {}
    for arch in ARCHS:
        net = ShootNet(pretrained=False, arch=arch).eval()
        with torch.inference_mode():
            assert tuple(net(torch.rand(1, 3, 64, 96)).shape) == (1, 2, 32, 48)
        sizes[arch] = (len(net.blocks), sum(p.numel() for p in net.parameters()))
    assert (sizes["s16"][0], sizes["s16-deep"][0], sizes["s32"][0]) == (8, 11, 16)  # blocks 0-7, 0-10, 0-15
    with pytest.raises(ValueError, match="unknown architecture 'x'"):
        ShootNet(pretrained=False, arch="x")


def test_a_gpu_that_is_not_there_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    torch = pytest.importorskip("torch", reason="the [train] extra (torch) is not installed")
    from teapluck.vision.learned.cli_train import missing_extra
    from teapluck.vision.learned.train import resolve_device
    if missing_extra() is not None:
        pytest.skip(f"the [train] extra is not installed ({missing_extra()} missing)")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device(torch, "auto") == torch.device("cpu")
    with pytest.raises(ValueError, match="not a device"):
        resolve_device(torch, "gpu")
    rc = vision_main(["train", str(tmp_path), "--out", str(tmp_path / "m.onnx"), "--seed", "0", "--device", "cuda"])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().splitlines() == [err.strip()] and "--device cuda" in err and "no CUDA" in err
    assert not (tmp_path / "m.onnx").exists()


def test_bf16_on_a_cpu_without_bf16_arithmetic_is_refused_in_one_line(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str],
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    torch = pytest.importorskip("torch", reason="the [train] extra (torch) is not installed")
    from teapluck.vision.learned.cli_train import missing_extra
    if missing_extra() is not None:
        pytest.skip(f"the [train] extra is not installed ({missing_extra()} missing)")
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    rc = vision_main(["train", str(tmp_path), "--out", str(tmp_path / "m.onnx"), "--seed", "0", "--precision", "bf16"])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().splitlines() == [err.strip()] and "--precision bf16" in err and "fp32" in err
    assert not (tmp_path / "m.onnx").exists()


@pytest.mark.slow
def test_a_bf16_run_repeats_and_exports_an_fp32_model(tea_shoot: Path, tmp_path: Path) -> None:
    torch = pytest.importorskip("torch", reason="the [train] extra (torch) is not installed")
    from teapluck.vision.learned.cli_train import missing_extra
    if missing_extra() is not None:
        pytest.skip(f"the [train] extra is not installed ({missing_extra()} missing)")
    import onnx

    from teapluck.vision.learned.model import LearnedModel
    from teapluck.vision.learned.train import cpu_has_bf16
    if not cpu_has_bf16(torch):
        pytest.skip("this CPU has no bf16 arithmetic (AVX-512 BF16 or AMX)")
    outs = [tmp_path / "a.onnx", tmp_path / "b.onnx"]
    for out in outs:
        assert vision_main(["train", str(tea_shoot), "--out", str(out), "--seed", "3", "--steps", "3",
                            "--max-tiles", "2", "--batch", "2", "--crop", "128", "--threads", "1", "--no-tune",
                            "--precision", "bf16"]) == 0
    assert outs[0].read_bytes() == outs[1].read_bytes()
    assert LearnedModel.from_file(outs[0]).meta_["precision"] == "bf16"
    inits = onnx.load(str(outs[0])).graph.initializer
    assert inits and {t.data_type for t in inits if t.dims} == {onnx.TensorProto.FLOAT}


def test_a_budget_run_is_not_shortened_by_its_slow_first_steps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """On a virtual clock the first ten steps cost 5 s and the rest 1 s: the
    step count must come from the 1 s steps, and the run must still end
    inside its budget (timed from the warm-up steps, it gave 30 steps)."""
    pytest.importorskip("torch", reason="the [train] extra (torch) is not installed")
    from types import SimpleNamespace

    import cv2
    import numpy as np

    import teapluck.vision.learned.train as T
    from teapluck.vision.dataset import Item

    items = []
    for k in range(2):
        img = np.full((96, 96, 3), (40, 120 + 20 * k, 60), np.uint8)
        cv2.imwrite(str(tmp_path / f"t{k}.png"), img)
        (tmp_path / f"t{k}.txt").write_text("0 0.3 0.3 0.6 0.3 0.6 0.6 0.3 0.6\n")
        items.append(Item(f"t{k}", tmp_path / f"t{k}.png", tmp_path / f"t{k}.txt", group="g"))
    now = [0.0]
    calls = [0]
    real_sample = T.sample

    def sample(*a, **k):  # each step draws `batch` samples: charge the step's virtual cost there
        calls[0] += 1
        now[0] += (5.0 if calls[0] <= 10 * 2 else 1.0) / 2
        return real_sample(*a, **k)

    monkeypatch.setattr(T, "sample", sample)
    monkeypatch.setattr(T, "time", SimpleNamespace(perf_counter=lambda: now[0]))
    cfg = T.TrainConfig(seed=0, budget_s=200.0, crop=64, batch=2, threads=1, pretrained=False, tune_post=False)
    said: list[str] = []
    r = T.train(items, tmp_path / "m.onnx", cfg, echo=said.append)
    # 200 s - 25 s export reserve - 50 s of slow steps - 20 s of timed ones leave 105 s of 1 s steps
    # (plus validation of the two tiles, estimated at 1 s per one-step epoch): 30 + 51 steps
    assert r.steps == r.meta["steps"] == 30 + int(105 / (1.04 + 1.0))
    assert not any("budget reached" in s for s in said)  # the count, not the guard, ended it
    assert now[0] <= cfg.budget_s
