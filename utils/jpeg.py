"""JPEG pictures: the one encoder for every camera the project records (a rig's
``teleop camera``, a replay's simulated cameras), and the decoder its exports read them
with. Pillow (libjpeg-turbo): its ``quality`` is
libjpeg's 1-100 scale, and on this project's frames it costs about what PyAV's ``mjpeg``
encoder does (docs/dependencies.md "Pillow (camera frames)")."""

from __future__ import annotations

import io

import numpy as np


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """``image`` (H, W, 3) uint8 RGB as JPEG bytes at ``quality`` (1-100)."""
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(image).save(out, format="JPEG", quality=quality)
    return out.getvalue()


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes as (H, W, 3) uint8 RGB."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))
