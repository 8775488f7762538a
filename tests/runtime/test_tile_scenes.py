"""The simulated rig on real labelled tiles (``--scene``): shoots at the
labelled outlines, plucked shoots filled in, bad sources refused in one line."""
from __future__ import annotations

import numpy as np
import pytest
from simhelpers import small_config

from teapluck.runtime.tiles import SceneError, TileSet
from teapluck.vision.dataset import default_root, read_polygons

DATA = default_root()
needs_data = pytest.mark.skipif(DATA is None, reason="the tea_shoot tiles (../shared/data/tea_shoot) are absent")
NAMES = ("NODE1_2024_08_17-16_11_52_1000_1184_2280_2464", "PDS232054_2023_09_19-16_02_10_1000_1184_2280_2464",
         "PDS232054_2023_11_24-16_01_47_0_0_1280_1280")  # 6, 13 and 2 shoots


@pytest.fixture
def tiles_dir(tmp_path):
    """Three tiles of the dev set, linked (never copied) into a small folder."""
    assert DATA is not None
    for sub in ("images", "labels"):
        (tmp_path / sub).mkdir()
    names = [n for n in NAMES if (DATA / "images" / f"{n}.jpg").is_file()]
    if len(names) < 2:  # the set changed: take its first tiles
        names = sorted(p.stem for p in (DATA / "images").glob("*.jpg"))[:3]
    for n in names:
        (tmp_path / "images" / f"{n}.jpg").symlink_to(DATA / "images" / f"{n}.jpg")
        (tmp_path / "labels" / f"{n}.txt").symlink_to(DATA / "labels" / f"{n}.txt")
    return tmp_path


@needs_data
def test_shoots_sit_at_the_labelled_outlines(tiles_dir):
    ts = TileSet.load(tiles_dir)
    assert len(ts) >= 2 and ts.size == (1280, 1280)
    sc = ts.scene(0)
    polys = read_polygons(ts.tiles[0].label, 1280, 1280)
    assert len(sc.shoots) == len(polys) and sc.image.shape == (1280, 1280, 3)
    for s, poly in zip(sc.shoots, polys):
        m = sc.shoot_mask(s.id)
        assert m[int(round(s.y)), int(round(s.x))] or abs(s.x - poly[:, 0].mean()) < s.size  # centroid on it
        ys, xs = np.nonzero(m)
        # the picking point is just beyond the outline's stem end
        d = np.hypot(xs - s.pick[0], ys - s.pick[1]).min()
        assert 0.5 <= d <= 4.0 and s.reach_px > 0
    assert sc.next_bush(np.random.default_rng(0), 5).index == 1


@needs_data
def test_a_pluck_fills_that_shoot_in_and_nothing_else(tiles_dir):
    sc = TileSet.load(tiles_dir).scene(0)
    s = max(sc.shoots, key=lambda s: sc.shoot_mask(s.id).sum())
    m = sc.shoot_mask(s.id).astype(bool)
    others = np.zeros_like(m)
    for t in sc.shoots:
        if t.id != s.id:
            others |= sc.shoot_mask(t.id).astype(bool)
    after = sc.without(s.id)
    img0, img1 = sc.image.astype(np.int32), after.image.astype(np.int32)
    ring = _ring(m, 12) & ~others
    # the outline now looks like its surroundings, not like the shoot it was
    before_gap = np.abs(img0[m].mean(0) - img0[ring].mean(0)).sum()
    after_gap = np.abs(img1[m].mean(0) - img0[ring].mean(0)).sum()
    assert after_gap < 0.5 * before_gap
    far = ~_ring(m, 40) & ~m
    assert np.array_equal(img0[far], img1[far])  # the rest of the frame is untouched
    assert s.id not in {t.id for t in after.shoots} and not (after.render()[1][m & ~others] > 0).any()
    assert np.array_equal(sc.image.astype(np.int32), img0)  # the scene before is unchanged


@needs_data
def test_a_torn_shoot_keeps_its_stem_end(tiles_dir):
    sc = TileSet.load(tiles_dir).scene(0)
    s = max(sc.shoots, key=lambda s: sc.shoot_mask(s.id).sum())
    after = sc.without(s.id, remnant=True)
    assert [t.remnant for t in after.shoots if t.id == s.id] == [True]
    left = after.shoot_mask(s.id).astype(bool)
    assert 0 < left.sum() < sc.shoot_mask(s.id).sum() and (after.render()[1][left] > 0).all()
    m = sc.shoot_mask(s.id).astype(bool)
    changed = np.abs(after.image.astype(np.int32) - sc.image.astype(np.int32)).sum(2) > 0
    ys, xs = np.nonzero(m & ~changed)
    assert xs.size > 0.2 * m.sum()  # part of it stays ...
    assert np.hypot(xs - s.pick[0], ys - s.pick[1]).mean() < np.hypot(*(np.nonzero(m)[::-1] - np.array(
        s.pick)[:, None])).mean()  # ... the part nearer the stem end


def _ring(m: np.ndarray, r: int) -> np.ndarray:
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(m.astype(np.uint8), k).astype(bool) & ~m


class _Oracle:
    """A vision stage that sees exactly the shoots still in the world (its
    ground-truth mask): the rig's own behaviour on real pixels, without a
    model's errors."""

    identity = {"kind": "oracle", "name": "ground truth", "sha256": "0" * 64}

    def __init__(self) -> None:
        self.world = None

    def __call__(self, bgr):
        from teapluck.vision.detect import sort_targets
        from teapluck.vocab.targets import Target

        sc = self.world.scene
        assert bgr.shape == sc.image.shape
        out = []
        for s in sc.shoots:
            x0, y0, c = sc.crops[s.id]
            ys, xs = np.nonzero(c)
            if xs.size < 40:
                continue
            out.append(Target((x0, y0, c.shape[1], c.shape[0]), int(xs.size),
                              (float(xs.mean() + x0), float(ys.mean() + y0)), s.pick, 1.0))
        return sort_targets(out)


@needs_data
def test_sim_on_tiles_plucks_and_the_shoots_leave_the_frame(tiles_dir, tmp_path):
    from teapluck.replays.check import check_log
    from teapluck.replays.logs import LogReader
    from teapluck.runtime.config import settle_clamp_stop
    from teapluck.runtime.recorder import McapRecorder
    from teapluck.runtime.run import build_sim, run_metadata
    from teapluck.vocab.clock import VirtualClock
    from teapluck.vocab.events import Start

    cfg = small_config(run={"plucks": 3}, sim={"scene": str(tiles_dir)},
                       camera={"width": 1280, "height": 1280, "fps": 2.0})
    tiles = TileSet.load(tiles_dir)
    stage, log = _Oracle(), tmp_path / "tiles.mcap"
    settle_clamp_stop(cfg.control, cfg.sim.protocol)  # as run_sim does, before the config is logged
    rec = McapRecorder(log, run_metadata(cfg, "sim", None, stage), threaded=False)
    try:
        core, machine, source, world = build_sim(cfg, rec, VirtualClock(), stage, tiles)
        stage.world = world
        first_scene = world.scene
        source.inject(Start(0))
        core.run()
        core.finger.close()
        world.finish()
    finally:
        rec.close()
    truth = [h for h in world.history]
    assert len(machine.attempts) == 3 and [h["outcome"] for h in truth].count("success") >= 2, truth
    # (the machine's camera check may call a pluck incomplete when a neighbouring shoot of a dense
    # canopy sits within its radius: what it says is its own; the world's truth is tested here)
    gone = [h["shoot"] for h in truth if h["outcome"] == "success"]
    assert not {s.id for s in world.scene.shoots} & set(gone) or world.bushes > 1
    assert check_log(log, allow_model_change=True).passed  # (the oracle is not a model --check rebuilds)
    import cv2

    frames = [cv2.imdecode(np.frombuffer(m.data[1], np.uint8), cv2.IMREAD_COLOR).astype(np.int32)
              for m in LogReader(log).messages({"/camera/image"})]
    assert frames[0].shape == (1280, 1280, 3)
    if world.bushes == 1:  # the logged frames show the plucked shoots gone, the rest as it was
        m = np.zeros((1280, 1280), bool)
        for sid in gone:
            m |= first_scene.shoot_mask(sid).astype(bool)
        diff = np.abs(frames[-1] - frames[0]).sum(2)
        assert diff[m].mean() > 30 and diff[~_ring(m, 60) & ~m].mean() < 12


@needs_data
def test_run_sim_on_tiles_with_the_paper_rule_logs_real_frames(tiles_dir, tmp_path):
    from teapluck.replays.check import check_log
    from teapluck.replays.logs import LogReader
    from teapluck.runtime.run import run_sim

    cfg = small_config(run={"plucks": 1}, sim={"scene": str(tiles_dir), "seed": 2}, camera={"fps": 2.0})
    log = tmp_path / "rule.mcap"
    res = run_sim(cfg, log)
    assert res.summary["attempts"] >= 1 or "no target" in res.exit_reason
    meta = LogReader(log).read_metadata()
    assert (meta["config"]["camera"]["width"], meta["config"]["camera"]["height"]) == (1280, 1280)
    assert meta["config"]["sim"]["scene"] == str(tiles_dir)
    assert check_log(log).passed


def test_bad_scene_sources_are_one_line_errors(tmp_path, capsys):
    from teapluck.runtime.cli import main

    (tmp_path / "empty").mkdir()
    (tmp_path / "notes.txt").write_text("hello")
    bad = tmp_path / "bad"
    (bad / "images").mkdir(parents=True)
    (bad / "labels").mkdir()
    (bad / "images" / "a.jpg").write_bytes(b"not a jpeg at all")
    (bad / "labels" / "a.txt").write_text("0 0.1 0.1 0.2 0.2 0.3 0.1\n")
    lab = tmp_path / "lab"
    (lab / "images").mkdir(parents=True)
    (lab / "labels").mkdir()
    import cv2

    cv2.imwrite(str(lab / "images" / "b.png"), np.zeros((64, 64, 3), np.uint8))
    (lab / "labels" / "b.txt").write_text("0 0.1 zz 0.2\n")
    cases = {tmp_path / "missing": "no such file or folder", tmp_path / "empty": "no image with its labels",
             tmp_path / "notes.txt": "not an image", bad: "not a readable image",
             lab: "not a YOLO segmentation line", lab / "images" / "b.png": "not a YOLO segmentation line"}
    (lab / "images" / "c.png").write_bytes(b"")
    for path, what in cases.items():
        with pytest.raises(SceneError, match=what):
            TileSet.load(path)
        assert main(["--sim", "--scene", str(path), "--no-log", "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and what in err[0] and str(path) in err[0], err
    with pytest.raises(SceneError, match="no label file"):
        cv2.imwrite(str(tmp_path / "lone.png"), np.zeros((8, 8, 3), np.uint8))
        TileSet.load(tmp_path / "lone.png")


def test_auto_vision_model_is_resolved_and_logged(tmp_path):
    from teapluck.replays.logs import LogReader
    from teapluck.runtime.config import REAL_FRAMES_MODEL, Config
    from teapluck.runtime.run import resolve_vision_model, run_sim

    assert Config().vision.model == "auto"
    cfg = small_config(run={"plucks": 1})
    run_sim(cfg, tmp_path / "a.mcap")  # synthetic scenes: the paper rule they were designed for
    meta = LogReader(tmp_path / "a.mcap").read_metadata()
    assert meta["config"]["vision"]["model"] == "linear" and meta["vision_model"]["kind"] == "linear"
    real = Config()
    resolve_vision_model(real, real_frames=True)
    assert real.vision.model == REAL_FRAMES_MODEL
    chosen = small_config(vision={"model": "linear"})
    resolve_vision_model(chosen, real_frames=True)
    assert chosen.vision.model == "linear"  # a choice is kept
