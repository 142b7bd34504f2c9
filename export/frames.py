"""A camera's frames for an export, decoded only when they are read.

A camera stream is JPEG pictures at their own times; an exported episode wants one picture a
frame, the camera's latest at or before it. Decoded up front, 60 s of a 640x480 camera at
30 fps is 1.7 GB; :class:`JpegFrames` keeps the JPEG payloads (about a tenth) and decodes one
picture at a time as the writer walks the frames (``export.lerobot``'s video encoding and
stats), so memory stays at the compressed stream.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from teleop_aog.export.errors import ExportError
from teleop_aog.utils.jpeg import decode_jpeg


class JpegFrames:
    """N frames (``shape`` (N, H, W, 3), uint8 RGB), frame k the picture ``payloads[pick[k]]``.

    Iterating decodes each picture once per run of frames that show it; indexing decodes the
    one picture. Every picture must have the first one's size (else :class:`ExportError`,
    naming ``source``). ``np.asarray`` gives the whole (N, H, W, 3) array.
    """

    dtype = np.dtype(np.uint8)
    ndim = 4

    def __init__(self, payloads: Sequence[bytes], pick: np.ndarray, source: str = "a camera"):
        if not len(payloads) or not len(pick):
            raise ExportError(f"{source}: no pictures")
        self.payloads, self.pick, self.source = payloads, np.asarray(pick, dtype=np.int64), source
        first = self._decode(int(self.pick[0]))
        self.shape = (len(self.pick), *first.shape)

    def _decode(self, i: int) -> np.ndarray:
        try:
            image = decode_jpeg(self.payloads[i])
        except Exception as exc:  # noqa: BLE001 - Pillow raises several kinds for a bad JPEG
            raise ExportError(f"{self.source}: picture {i} is not a readable JPEG ({type(exc).__name__}: {exc})") from None
        if hasattr(self, "shape") and image.shape != self.shape[1:]:
            raise ExportError(f"{self.source}: picture {i} is {image.shape[1]}x{image.shape[0]}, "
                              f"the first {self.shape[2]}x{self.shape[1]}: one size a camera")
        return image

    def __len__(self) -> int:
        return len(self.pick)

    def __iter__(self) -> Iterator[np.ndarray]:
        last, image = -1, None
        for i in self.pick:
            if i != last:
                last, image = int(i), self._decode(int(i))
            yield image

    def __getitem__(self, k: int) -> np.ndarray:
        return self._decode(int(self.pick[k]))

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = np.stack(list(self))
        return out if dtype is None else out.astype(dtype)


def frames_at(times_ns: np.ndarray, payloads: Sequence[bytes], at_ns: np.ndarray, source: str = "a camera") -> JpegFrames:
    """The pictures (taken at ``times_ns``, sorted) shown at ``at_ns``: each frame the latest
    picture at or before it, the first picture before the first."""
    pick = np.clip(np.searchsorted(np.asarray(times_ns), at_ns, side="right") - 1, 0, len(payloads) - 1)
    return JpegFrames(payloads, pick, source)
