"""Cameras behind one interface.

A camera yields :class:`Frame` objects: BGR uint8 images stamped on the core's
clock. Live cameras (OpenCV and image-folder cameras) run on a
thread of their own and keep only the newest frame, counting drops; the
synthetic camera renders a :class:`~teapluck.drivers.scenes.Scene` and is
stepped by the simulation in virtual time.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from teapluck.drivers.scenes import Scene
from teapluck.vocab.errors import DeviceError

if TYPE_CHECKING:
    from teapluck.vocab.clock import Clock


class CameraError(DeviceError):
    """The camera could not be opened or stopped delivering frames."""


@dataclass(frozen=True)
class Frame:
    index: int
    t_ns: int
    image: np.ndarray  # H x W x 3 BGR uint8


class Camera(ABC):
    """A source of frames. ``close`` is idempotent."""

    dropped: int = 0

    @abstractmethod
    def read(self, t_ns: int | None = None) -> Frame | None:
        """Simulation passes ``t_ns``: the frame as of that time. A live camera
        is called with None: it waits (up to about a second) for its next
        frame and stamps it at capture on its clock; None if none came."""

    def close(self) -> None:
        pass

    def __enter__(self) -> "Camera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SyntheticCamera(Camera):
    """Renders a scene, and adds sensor noise from a seeded generator.

    Rendering and noise are paid once per scene (the scene changes only when
    a shoot is plucked): ``noise_frames`` noisy versions are made then and
    handed out in turn. Per frame the camera costs nothing, as a real
    camera's capture (done in C, outside the GIL) costs the host nothing --
    so a simulated or paced run loads the core as a real rig would.
    """

    def __init__(self, scene: Scene, rng: np.random.Generator, noise: float = 3.0,
                 noise_frames: int = 4) -> None:
        self.scene = scene
        self.rng = rng
        self.noise = noise
        self.noise_frames = max(1, noise_frames)
        self._index = 0
        self._frames: list[np.ndarray] | None = None

    def set_scene(self, scene: Scene) -> None:
        self.scene = scene
        self._frames = None

    def _render(self) -> list[np.ndarray]:
        img = self.scene.render()[0]
        if self.noise <= 0:
            return [img]
        k = int(self.noise)
        out = []
        for _ in range(self.noise_frames):
            n = self.rng.integers(-k, k + 1, size=img.shape, dtype=np.int16)
            out.append(np.clip(img.astype(np.int16) + n, 0, 255).astype(np.uint8))
        return out

    def read(self, t_ns: int | None = None) -> Frame:
        if self._frames is None:
            self._frames = self._render()
        img = self._frames[self._index % len(self._frames)]
        f = Frame(self._index, int(t_ns or 0), img)
        self._index += 1
        return f


# -- live cameras ---------------------------------------------------------------

_IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class OpenCVCamera(Camera):
    """A camera (device index), video file or stream URL through OpenCV.

    A capture thread of its own grabs frames as fast as the source gives them,
    stamps each at capture with the injected clock and keeps only the newest:
    a slow consumer (the vision stage) gets the latest picture, never a stale
    queue, and :attr:`dropped` counts the frames it never saw. Requested
    width, height and fps are asked of the driver; :attr:`info` says what it
    granted. A file ends: then ``read`` returns None.
    """

    def __init__(self, source: int | str, clock: "Clock", width: int | None = None,
                 height: int | None = None, fps: float | None = None, *,
                 wait_s: float = 1.0) -> None:
        import threading

        import cv2

        self.source, self.clock, self.wait_s = source, clock, wait_s
        self.dropped = 0
        self.captured = 0
        self._index = 0
        src = int(source) if isinstance(source, str) and source.isdigit() else source
        if isinstance(src, str) and "://" not in src and not Path(src).exists():
            raise CameraError(f"cannot open camera: no such file {src}")
        prev = _quiet_opencv()
        try:
            cap = cv2.VideoCapture(src)
            if cap.isOpened():
                for prop, v in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                                (cv2.CAP_PROP_FPS, fps)):
                    if v:
                        cap.set(prop, float(v))
        finally:
            _restore_opencv(prev)
        if not cap.isOpened():
            hint = (" (is it plugged in? is your user in the 'video' group? is another program using it?)"
                    if isinstance(src, int) else "")
            raise CameraError(f"cannot open camera {source!r}{hint}")
        self._cap = cap
        self.info = {"source": str(source), "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                     "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                     "fps": float(cap.get(cv2.CAP_PROP_FPS)),
                     "requested": {"width": width, "height": height, "fps": fps}}
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._returned = -1
        self._ended = False
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._capture, name="camera-capture", daemon=True)
        self._thread.start()

    def _capture(self) -> None:
        while not self._stop.is_set():
            try:
                ok, img = self._cap.read()
            except Exception as e:  # cv2.error: the device went away
                ok, self._error = False, str(e)
            t = self.clock.now_ns()
            with self._cond:
                if not ok:
                    self._ended = True
                    self._cond.notify_all()
                    return
                if img.ndim == 2:
                    import cv2
                    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
                if self._latest is not None and self._latest.index != self._returned:
                    self.dropped += 1
                self._latest = Frame(self._index, t, img)
                self._index += 1
                self.captured += 1
                self._cond.notify_all()

    def read(self, t_ns: int | None = None) -> Frame | None:
        """The newest frame not yet returned, waiting up to ``wait_s``; None if
        none came (or the file ended)."""
        with self._cond:
            self._cond.wait_for(lambda: self._ended or (
                self._latest is not None and self._latest.index != self._returned), self.wait_s)
            f = self._latest
            if f is None or f.index == self._returned:
                return None
            self._returned = f.index
            return f

    @property
    def ended(self) -> bool:
        return self._ended

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._cap.release()


class ImageFolderCamera(Camera):
    """The images of a folder, in name order, as frames: for trying the vision
    stage on recorded pictures with the live code path.

    In simulation or replay (``read(t_ns)``) each call gives the next image at
    that time. Live (``read()``) the image is stamped with ``clock``; with
    ``fps`` set the camera paces itself to that rate. ``loop`` starts over at
    the end; otherwise ``read`` returns None once the images are used up.
    """

    def __init__(self, folder: str | Path, clock: "Clock | None" = None, fps: float | None = None,
                 loop: bool = False) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise CameraError(f"cannot open image folder {self.folder}: not a directory")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in _IMAGE_EXTS)
        if not self.files:
            raise CameraError(f"no images ({', '.join(_IMAGE_EXTS)}) in {self.folder}")
        self.clock, self.fps, self.loop = clock, fps, loop
        self._index = 0
        self._next_due: int | None = None

    def read(self, t_ns: int | None = None) -> Frame | None:
        import time

        import cv2

        i = self._index
        if i >= len(self.files) and not self.loop:
            return None
        path = self.files[i % len(self.files)]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise CameraError(f"cannot read image {path}")
        if t_ns is None:
            if self.clock is None:
                raise CameraError("a live ImageFolderCamera needs a clock")
            if self.fps:
                now = self.clock.now_ns()
                due = self._next_due if self._next_due is not None else now
                if due > now:
                    time.sleep((due - now) / 1e9)  # pacing a live source is waiting on real time
                self._next_due = max(due, now) + int(1e9 / self.fps)
            t_ns = self.clock.now_ns()
        self._index += 1
        return Frame(i, int(t_ns), img)


def _quiet_opencv() -> int | None:
    """Silence OpenCV's own warnings while probing a source (library code
    never prints); returns the previous level."""
    try:
        import cv2
        prev = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        return prev
    except Exception:  # pragma: no cover - an OpenCV without the logging module
        return None


def _restore_opencv(prev: int | None) -> None:
    if prev is not None:
        import cv2
        cv2.utils.logging.setLogLevel(prev)
