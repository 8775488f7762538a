"""Cameras behind one interface.

A camera yields :class:`Frame` objects: BGR uint8 images stamped on the core's
clock. Live cameras (issue 4 adds OpenCV and image-folder cameras) run on a
thread of their own and keep only the newest frame, counting drops; the
synthetic camera renders a :class:`~teapluck.drivers.scenes.Scene` and is
stepped by the simulation in virtual time.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from teapluck.drivers.scenes import Scene


class CameraError(Exception):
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
    """Renders a scene; re-renders only when the scene changes, and adds
    per-frame sensor noise from a seeded generator."""

    def __init__(self, scene: Scene, rng: np.random.Generator, noise: float = 3.0) -> None:
        self.scene = scene
        self.rng = rng
        self.noise = noise
        self._index = 0
        self._image: np.ndarray | None = None

    def set_scene(self, scene: Scene) -> None:
        self.scene = scene
        self._image = None

    def read(self, t_ns: int | None = None) -> Frame:
        if self._image is None:
            self._image = self.scene.render()[0]
        img = self._image
        if self.noise > 0:
            n = self.rng.integers(-int(self.noise), int(self.noise) + 1, size=img.shape, dtype=np.int16)
            img = np.clip(img.astype(np.int16) + n, 0, 255).astype(np.uint8)
        f = Frame(self._index, int(t_ns or 0), img)
        self._index += 1
        return f
