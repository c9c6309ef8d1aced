"""Video files, written atomically: frames go to a temporary name beside the target (a dot name
that no glob of ours picks up), renamed into place when the file is whole.

MP4: H.264 (libx264, yuv420p) through PyAV, which LeRobot itself encodes with
(lerobot.datasets.video_utils); H.264 plays in every browser and player. GIF: Pillow (matplotlib's
own image library), one adaptive palette per frame.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

CODEC_OPTIONS = {"preset": "veryfast", "crf": "23"}
MP4_OPTIONS = {"movflags": "+faststart"}   # the index first: a browser plays it while it loads


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp")


class Mp4Writer:
    """`add(frame)` RGB (H, W, 3) uint8 frames of one size (H and W even), then `close()`;
    `abort()` leaves nothing behind."""

    def __init__(self, path: str | Path, fps: int):
        import av

        self.path = Path(path)
        self.tmp = _tmp(self.path)
        self.container = av.open(str(self.tmp), "w", format="mp4", options={"movflags": MP4_OPTIONS["movflags"]})
        self.fps, self.stream = fps, None

    def add(self, frame: np.ndarray) -> None:
        import av

        if self.stream is None:
            self.stream = self.container.add_stream("libx264", rate=self.fps, options=CODEC_OPTIONS)
            self.stream.height, self.stream.width = frame.shape[:2]
            self.stream.pix_fmt = "yuv420p"
        for packet in self.stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
            self.container.mux(packet)

    def close(self) -> None:
        if self.stream is not None:
            for packet in self.stream.encode():
                self.container.mux(packet)
        self.container.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        try:
            self.container.close()
        finally:
            self.tmp.unlink(missing_ok=True)


class GifWriter:
    """The same interface for a GIF (frames held in memory: episodes are 51 frames)."""

    def __init__(self, path: str | Path, fps: int):
        self.path, self.fps, self.frames = Path(path), fps, []

    def add(self, frame: np.ndarray) -> None:
        from PIL import Image

        self.frames.append(Image.fromarray(frame).quantize(colors=128, method=Image.Quantize.MEDIANCUT,
                                                             dither=Image.Dither.NONE))

    def close(self) -> None:
        tmp = _tmp(self.path)
        first, *rest = self.frames
        first.save(tmp, format="GIF", save_all=True, append_images=rest, duration=round(1000 / self.fps), loop=0,
                   optimize=True)
        os.replace(tmp, self.path)

    def abort(self) -> None:
        self.frames = []


def read_mp4(path: str | Path) -> np.ndarray:
    """The frames of an MP4 as RGB (N, H, W, 3) uint8 (tests, the notebook)."""
    import av

    with av.open(str(path)) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
