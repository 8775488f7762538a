"""The learned shoot-instance model at run time: an ONNX file run by
onnxruntime (one intra-op thread by default), post-processed in numpy/OpenCV.

The file is what ``teapluck-vision train`` exports. Its metadata property
``teapluck`` is JSON ``{"format": "teapluck-shoot-instances", "version": 1,
"scale": s, "colour": c, ...}``: the frame is resized by ``s`` (INTER_AREA),
with ``c = "median"`` each colour channel is scaled so that its median over
the frame becomes 0.5 (white balance and exposure in one: the cameras'
casts differ), padded to a multiple of 32 and given as float32 RGB,
N x 3 x H x W; the output is
N x 2 x H/2 x W/2 (see :mod:`.net` and :mod:`.post`). A file that is not
ONNX, is truncated, lacks that metadata, has another version or another
input/output shape raises :class:`LearnedModelError` naming the file.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from teapluck.vision.detect import target_order
from teapluck.vision.learned.post import PostParams, instances, targets_of
from teapluck.vision.model import ModelFileError
from teapluck.vision.segment import check_frame
from teapluck.vocab.targets import Target

FORMAT = "teapluck-shoot-instances"
VERSION = 1
META_KEY = "teapluck"
STRIDE = 32
COLOUR_MEDIAN = 0.5  # where "colour": "median" puts each channel's median
GAIN_LIMITS = (0.25, 4.0)  # a black or blown-out frame is not amplified without bound


class LearnedModelError(ModelFileError):
    """A learned model file cannot be used (the message names the file)."""


def default_path() -> Path:
    """The model shipped with the package (trained on all 164 tea_shoot tiles)."""
    return Path(__file__).resolve().parent / "default.onnx"


def colour_gains(img: np.ndarray) -> np.ndarray:
    """Per-channel gains (float32, the image's channel order) that move each
    channel's median of the uint8 image ``img`` to :data:`COLOUR_MEDIAN`
    (exact medians from 256-bin histograms)."""
    n = img.shape[0] * img.shape[1]
    med = np.empty(3, np.float32)
    for c in range(3):
        cum = np.cumsum(cv2.calcHist([img], [c], None, [256], [0, 256]).ravel())
        med[c] = (int(np.searchsorted(cum, n / 2)) + 0.5) / 255
    return np.clip(COLOUR_MEDIAN / med, *GAIN_LIMITS).astype(np.float32)


def prepare(bgr: np.ndarray, scale: float, colour: str = "") -> tuple[np.ndarray, tuple[int, int]]:
    """The network input of one frame (1 x 3 x H x W float32 RGB, 0..1 or
    median-normalised with ``colour="median"``, zero padded to a multiple of
    32) and the (width, height) of its valid part."""
    h, w = bgr.shape[:2]
    sw, sh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
    small = cv2.resize(bgr, (sw, sh), interpolation=cv2.INTER_AREA) if (sw, sh) != (w, h) else bgr
    ph, pw = -(-sh // STRIDE) * STRIDE, -(-sw // STRIDE) * STRIDE
    x = np.zeros((1, 3, ph, pw), np.float32)
    x[0, :, :sh, :sw] = small[:, :, ::-1].transpose(2, 0, 1)
    gain = np.full(3, 1 / 255, np.float32)
    if colour == "median":
        gain *= colour_gains(small)[::-1]
    x[0] *= gain[:, None, None]
    return x, (sw, sh)


def _session(path: Path, data: bytes, threads: int) -> Any:
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types for every parse/graph error
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise LearnedModelError(f"{path}: not a readable ONNX model ({first[:160]})") from None


def _check(path: Path, sess: Any) -> dict[str, Any]:
    props = sess.get_modelmeta().custom_metadata_map
    if META_KEY not in props:
        raise LearnedModelError(f"{path}: an ONNX model, but not a teapluck shoot-instance model "
                                f"(no '{META_KEY}' metadata); train one with 'teapluck-vision train'")
    try:
        meta = json.loads(props[META_KEY])
    except ValueError:
        raise LearnedModelError(f"{path}: its '{META_KEY}' metadata is not JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise LearnedModelError(f"{path}: metadata format is not {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise LearnedModelError(f"{path}: model version {meta.get('version')!r}, this teapluck reads version "
                                f"{VERSION}; retrain it with 'teapluck-vision train'")
    if meta.get("colour", "") not in ("", "median"):
        raise LearnedModelError(f"{path}: metadata colour {meta.get('colour')!r} is not 'median' or absent")
    scale = meta.get("scale")
    if not isinstance(scale, (int, float)) or not 0.05 <= float(scale) <= 4:
        raise LearnedModelError(f"{path}: metadata scale {scale!r} is not a number in 0.05..4")
    ins, outs = sess.get_inputs(), sess.get_outputs()
    if len(ins) != 1 or len(ins[0].shape) != 4 or ins[0].shape[1] != 3 or ins[0].type != "tensor(float)":
        got = [(i.name, i.shape, i.type) for i in ins]
        raise LearnedModelError(f"{path}: needs one float input N x 3 x H x W, has {got}")
    if len(outs) != 1 or len(outs[0].shape) != 4 or outs[0].shape[1] != 2:
        got = [(o.name, o.shape) for o in outs]
        raise LearnedModelError(f"{path}: needs one output N x 2 x H/2 x W/2, has {got}")
    return meta


class LearnedModel:
    """Frame -> shoot instances. ``run`` maps a prepared input to the maps
    (onnxruntime for a file; the training loop passes its torch network)."""

    kind = "learned"

    def __init__(self, run: Callable[[np.ndarray], np.ndarray], scale: float, name: str = "learned",
                 sha256: str = "", meta: dict[str, Any] | None = None, post: PostParams = PostParams(),
                 colour: str = "") -> None:
        self.run, self.scale, self.name, self.sha256 = run, float(scale), name, sha256
        self.meta_ = dict(meta or {})
        self.post, self.colour = post, colour

    @classmethod
    def from_file(cls, path: Path | str, threads: int = 1, name: str | None = None) -> "LearnedModel":
        path = Path(path)
        try:
            data = path.read_bytes()
        except OSError as e:
            raise LearnedModelError(f"{path}: cannot read model file ({e.strerror or e})") from None
        if not data:
            raise LearnedModelError(f"{path}: empty file, not an ONNX model")
        sess = _session(path, data, threads)
        meta = _check(path, sess)
        in_name = sess.get_inputs()[0].name
        post = PostParams(**{k: meta[k] for k in ("fg", "core", "min_px") if k in meta})

        def run(x: np.ndarray) -> np.ndarray:
            return sess.run(None, {in_name: x})[0]

        return cls(run, float(meta["scale"]), name or path.name, hashlib.sha256(data).hexdigest(), meta, post,
                   meta.get("colour", ""))

    def prepare(self, bgr: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
        """The network input of ``bgr`` (see :func:`prepare`)."""
        return prepare(bgr, self.scale, self.colour)

    def _instances(self, bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        check_frame(bgr)
        x, size = self.prepare(bgr)
        maps = np.asarray(self.run(x))[0].astype(np.float32, copy=False)
        lab, prob = instances(maps, size, self.post)
        return lab, prob, bgr.shape[1] / size[0]

    def _targets(self, lab: np.ndarray, prob: np.ndarray, factor: float, min_area: int, max_area: int
                 ) -> list[tuple[Target, int]]:
        ts, labs = targets_of(lab, prob, factor, min_area, max_area)
        return sorted(zip(ts, labs), key=lambda p: target_order(p[0]))

    def analyse(self, bgr: np.ndarray, min_area: int, max_area: int) -> tuple[np.ndarray, np.ndarray, tuple[Target, ...], tuple[int, ...]]:
        """(0/255 mask, int32 label image at the frame's size, targets in
        target order, their labels)."""
        lab, prob, factor = self._instances(bgr)
        pairs = self._targets(lab, prob, factor, min_area, max_area)
        keep = np.zeros(int(lab.max()) + 1, np.int32)
        for t, k in pairs:
            keep[k] = k
        full = cv2.resize(keep[lab], (bgr.shape[1], bgr.shape[0]), interpolation=cv2.INTER_NEAREST)
        mask = np.where(full > 0, 255, 0).astype(np.uint8)
        return mask, full, tuple(p[0] for p in pairs), tuple(p[1] for p in pairs)

    def targets(self, bgr: np.ndarray, min_area: int, max_area: int, open_px: int = 3, pick: str = "below"
                ) -> tuple[Target, ...]:
        """The targets alone (no frame-size label image); same as ``analyse``'s."""
        lab, prob, factor = self._instances(bgr)
        return tuple(p[0] for p in self._targets(lab, prob, factor, min_area, max_area))

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        lab, _, _ = self._instances(bgr)
        return cv2.resize(np.where(lab > 0, 255, 0).astype(np.uint8), (bgr.shape[1], bgr.shape[0]),
                          interpolation=cv2.INTER_NEAREST)

    def meta(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "sha256": self.sha256, **self.meta_}
