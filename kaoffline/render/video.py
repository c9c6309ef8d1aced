"""Video files, written atomically: frames go to a temporary name beside the target (a dot name
that no glob of ours picks up), renamed into place when the file is whole.

MP4: H.264 (libx264, yuv420p) through PyAV, which LeRobot itself encodes with
(lerobot.datasets.video_utils); H.264 plays in every browser and player. GIF: Pillow (matplotlib's
own image library), one adaptive palette per frame.
"""

from __future__ import annotations

import os
import queue
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np

# superfast on one thread: the renderer already keeps the cores busy, and x264's own threads and
# slower presets cost it frames; the price is bigger files (docs/benchmarks.md, "Rendering")
CODEC_OPTIONS = {"preset": "superfast", "crf": "23", "threads": "1"}
MP4_OPTIONS = {"movflags": "+faststart"}  # the index first: a browser plays it while it loads


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp")


class Mp4Writer:
    """`add(frame, duration)` RGB (H, W, 3) uint8 frames of one size (H and W even), shown for
    `duration` frame intervals (a held frame is encoded once: the timestamps carry the hold), then
    `close()`; `abort()` leaves nothing behind. Frames are encoded on a thread of their own (x264
    runs without the GIL), overlapping the next picture's rendering (bench/render.py)."""

    def __init__(self, path: str | Path, fps: int):
        import av

        self.path = Path(path)
        self.tmp = _tmp(self.path)
        self.container = av.open(str(self.tmp), "w", format="mp4", options=MP4_OPTIONS)
        self.fps, self.stream, self.pts = fps, None, 0
        self.queue: queue.Queue = queue.Queue(maxsize=8)
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._encode, daemon=True)
        self.thread.start()

    def _encode(self) -> None:
        import av

        while (item := self.queue.get()) is not None:
            if self.error is not None:
                continue  # drain: add() raises the error
            frame, pts = item
            try:
                if self.stream is None:
                    self.stream = self.container.add_stream("libx264", rate=self.fps, options=CODEC_OPTIONS)
                    self.stream.height, self.stream.width = frame.shape[:2]
                    self.stream.pix_fmt = "yuv420p"
                    self.stream.codec_context.time_base = Fraction(1, self.fps)
                f = av.VideoFrame.from_ndarray(frame, format="rgb24")
                f.pts, f.time_base = pts, Fraction(1, self.fps)
                for packet in self.stream.encode(f):
                    self.container.mux(packet)
            except BaseException as e:  # noqa: BLE001 - handed to the caller's thread
                self.error = e

    def _check(self) -> None:
        if self.error is not None:
            raise self.error

    def add(self, frame: np.ndarray, duration: int = 1) -> None:
        self._check()
        self.queue.put((frame, self.pts))
        self.pts += duration

    def _finish(self) -> None:
        if self.thread.is_alive():
            self.queue.put(None)
            self.thread.join()

    def close(self) -> None:
        self._finish()
        self._check()
        if self.stream is not None:
            for packet in self.stream.encode():
                self.container.mux(packet)
        self.container.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        try:
            self._finish()
            self.container.close()
        finally:
            self.tmp.unlink(missing_ok=True)


class GifWriter:
    """The same interface for a GIF (frames held in memory: episodes are 51 frames)."""

    def __init__(self, path: str | Path, fps: int):
        self.path, self.fps, self.frames, self.durations = Path(path), fps, [], []

    def add(self, frame: np.ndarray, duration: int = 1) -> None:
        from PIL import Image

        self.frames.append(
            Image.fromarray(frame).quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        )
        self.durations.append(round(1000 * duration / self.fps))

    def close(self) -> None:
        tmp = _tmp(self.path)
        first, *rest = self.frames
        first.save(tmp, format="GIF", save_all=True, append_images=rest, duration=self.durations, loop=0, optimize=True)
        os.replace(tmp, self.path)

    def abort(self) -> None:
        self.frames = []


def read_mp4(path: str | Path, times: bool = False):
    """The frames of an MP4 as RGB (N, H, W, 3) uint8; with `times`, also each frame's start in
    seconds (N,) (a held frame lasts longer)."""
    import av

    with av.open(str(path)) as c:
        frames = list(c.decode(video=0))
    rgb = np.stack([f.to_ndarray(format="rgb24") for f in frames])
    return (rgb, np.array([float(f.time) for f in frames])) if times else rgb
