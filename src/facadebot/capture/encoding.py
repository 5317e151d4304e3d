"""The image encoding of a capture: JPEG at a configured quality, or PNG (lossless).

Pure (OpenCV's encoder, no I/O): the daemon calls :func:`encode_image` on the frame it
grabbed, then :meth:`facadebot.capture.spool.Spool.write` with the bytes.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.config.schema import CaptureSection

Encoding = Literal["jpeg", "png"]


def encode_image(
    image: npt.NDArray[np.uint8], encoding: Encoding, *, jpeg_quality: int = 90
) -> bytes:
    """``image`` (H × W grey or H × W × 3 BGR, uint8) as JPEG (quality 1–100) or PNG bytes."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f"expected a non-empty uint8 image, got {image.dtype} {image.shape}")
    if image.ndim == 3 and image.shape[2] not in (1, 3):
        raise ValueError(f"expected 1 or 3 channels, got {image.shape[2]}")
    if encoding == "jpeg":
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be 1–100 (got {jpeg_quality})")
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    elif encoding == "png":
        ok, buf = cv2.imencode(".png", image)
    else:
        raise ValueError(f"unknown encoding {encoding!r} (jpeg or png)")
    if not ok:
        raise ValueError(f"OpenCV could not encode the image as {encoding}")
    return bytes(buf)


def encode_for(image: npt.NDArray[np.uint8], capture: CaptureSection) -> bytes:
    """:func:`encode_image` with ``[capture] encoding`` and ``jpeg_quality``."""
    return encode_image(image, capture.encoding, jpeg_quality=capture.jpeg_quality)
