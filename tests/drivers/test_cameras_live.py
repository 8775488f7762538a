"""OpenCV and image-folder cameras (a video file and a folder stand in for
the USB camera)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from teapluck.drivers.camera import CameraError, ImageFolderCamera, OpenCVCamera
from teapluck.vocab.clock import MonotonicClock, VirtualClock


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    assert w.isOpened()
    for i in range(12):
        w.write(np.full((48, 64, 3), 20 * i, np.uint8))
    w.release()
    return path


def test_opencv_file_frames_and_drops(video) -> None:
    clock = MonotonicClock()
    with OpenCVCamera(str(video), clock, 64, 48, 30) as cam:
        assert cam.info["width"] == 64 and cam.info["height"] == 48
        frames = []
        while True:
            f = cam.read()
            if f is None:
                break
            frames.append(f)
        assert frames and frames[0].image.shape == (48, 64, 3) and frames[0].image.dtype == np.uint8
        idx = [f.index for f in frames]
        assert idx == sorted(set(idx))
        assert cam.captured == 12
        assert cam.dropped == 12 - len(frames)  # a file decodes faster than we read: newest wins
        ts = [f.t_ns for f in frames]
        assert ts == sorted(ts) and ts[-1] <= clock.now_ns()
        assert cam.ended and cam.read() is None


def test_opencv_cannot_open() -> None:
    with pytest.raises(CameraError, match="no such file"):
        OpenCVCamera("/nonexistent/clip.mp4", MonotonicClock())
    with pytest.raises(CameraError, match="cannot open camera 57"):
        OpenCVCamera(57, MonotonicClock())


def test_image_folder(tmp_path) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"img{i:02d}.png"), np.full((10, 12, 3), i * 50, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    cam = ImageFolderCamera(tmp_path)
    frames = [cam.read(t) for t in (0, 100, 200)]
    assert [f.index for f in frames] == [0, 1, 2] and [f.t_ns for f in frames] == [0, 100, 200]
    assert [int(f.image[0, 0, 0]) for f in frames] == [0, 50, 100]
    assert cam.read(300) is None
    clock = VirtualClock(5_000)
    live = ImageFolderCamera(tmp_path, clock, loop=True)
    got = [live.read() for _ in range(5)]
    assert [f.t_ns for f in got] == [5_000] * 5 and int(got[3].image[0, 0, 0]) == 0


def test_image_folder_errors(tmp_path) -> None:
    with pytest.raises(CameraError, match="not a directory"):
        ImageFolderCamera(tmp_path / "missing")
    with pytest.raises(CameraError, match="no images"):
        ImageFolderCamera(tmp_path)
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(CameraError, match="cannot read image"):
        ImageFolderCamera(tmp_path).read(0)
