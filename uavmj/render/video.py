"""Writing frames: mp4 (h264 through imageio-ffmpeg's bundled ffmpeg) or gif by suffix; png stills.

>>> with VideoWriter("renders/duel.mp4", fps=20) as video:
...     video.append(frame)          # (H, W, 3) uint8
"""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import imageio.v3 as iio
import numpy as np
from PIL import Image

__all__ = ["VIDEO_SUFFIXES", "VideoWriter", "video_format", "write_still"]

VIDEO_SUFFIXES = {".mp4": "mp4", ".gif": "gif"}


def video_format(path: str | Path) -> str:
    """``"mp4"`` or ``"gif"`` from the file's suffix; anything else raises ValueError."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(
            f"video file {str(path)!r} must end in .mp4 or .gif (got {suffix or 'no suffix'!r})"
        )
    return VIDEO_SUFFIXES[suffix]


def _even(frame: np.ndarray) -> np.ndarray:
    """Pad to even height and width by repeating the last row/column (h264 yuv420p needs it)."""
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return frame


class VideoWriter:
    """Frames to a video file, written as they come (mp4) or on :meth:`close` (gif).

    Args:
      path: ``.mp4`` (h264, yuv420p, plays everywhere) or ``.gif`` (looping, palette per frame).
      fps: frames per second.
      quality: mp4 quality 0-10 (imageio-ffmpeg's scale; 10 is best).
    """

    def __init__(self, path: str | Path, fps: float = 20, quality: float = 7) -> None:
        self.path = Path(path)
        self.format = video_format(self.path)
        if fps <= 0:
            raise ValueError(f"fps = {fps} must be > 0")
        self.fps = float(fps)
        self.frames = 0
        self._shape: tuple[int, ...] | None = None
        self._gif: list = []
        self._writer = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.format == "mp4":
            self._writer = imageio.get_writer(
                str(self.path),
                format="FFMPEG",
                mode="I",
                fps=self.fps,
                codec="libx264",
                quality=quality,
                pixelformat="yuv420p",
                macro_block_size=1,
                ffmpeg_log_level="error",
            )

    def append(self, frame: np.ndarray) -> None:
        """Add one ``(H, W, 3)`` uint8 frame; every frame must have the first one's size."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"a frame must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self._shape is None:
            self._shape = frame.shape
        elif frame.shape != self._shape:
            raise ValueError(f"frame size {frame.shape} differs from the first {self._shape}")
        if self.format == "mp4":
            self._writer.append_data(_even(frame))
        else:
            # Palette images take a third of the memory of RGB ones until close() writes them.
            self._gif.append(
                Image.fromarray(frame).quantize(colors=128, method=Image.Quantize.FASTOCTREE)
            )
        self.frames += 1

    def close(self) -> Path:
        """Finish the file; returns its path."""
        if self.format == "mp4":
            if self._writer is not None:
                self._writer.close()  # imageio-ffmpeg starts ffmpeg at the first frame
                self._writer = None
        elif self._gif:
            first, rest = self._gif[0], self._gif[1:]
            first.save(
                self.path,
                save_all=True,
                append_images=rest,
                duration=max(int(round(1000 / self.fps)), 20),
                loop=0,
                optimize=False,
                disposal=1,
            )
            self._gif = []
        return self.path

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_still(path: str | Path, frame: np.ndarray) -> Path:
    """Write one frame as an image (png, or any format imageio knows by the suffix)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.asarray(frame, dtype=np.uint8))
    return path
