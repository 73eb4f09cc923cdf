"""Letterboxing as Ultralytics does it, in numpy (OpenCV used when importable).

The rounding rules mirror ``ultralytics.data.augment.LetterBox`` exactly, so the boxes we
scale back land where Ultralytics puts them on the same ONNX.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

PAD_VALUE = 114


@dataclass(frozen=True)
class Letterbox:
    """Where the original frame sits inside the network input."""

    orig_hw: tuple[int, int]
    input_hw: tuple[int, int]
    gain_x: float
    gain_y: float
    pad_x: int
    pad_y: int


def resize_bilinear(image: NDArray[np.uint8], *, width: int, height: int) -> NDArray[np.uint8]:
    """Bilinear resize with OpenCV's ``INTER_LINEAR`` conventions.

    Uses ``cv2.resize`` when OpenCV is installed (bit-identical to Ultralytics). The numpy
    fallback uses the same half-pixel sampling and 11-bit fixed-point weights, and lands
    within one grey level of OpenCV.
    """
    h0, w0 = image.shape[:2]
    if (h0, w0) == (height, width):
        return image
    try:
        # deferred: cv2 is optional (the camera extra)
        import cv2
    except ImportError:
        return _resize_bilinear_np(image, width=width, height=height)
    resized = cv2.resize(image, (width, height), interpolation=cv2.INTER_LINEAR)
    return np.asarray(resized, dtype=np.uint8)


def _coeffs(n_src: int, n_dst: int) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
    scale = np.float32(n_src / n_dst)
    f = (np.arange(n_dst, dtype=np.float32) + np.float32(0.5)) * scale - np.float32(0.5)
    i = np.floor(f).astype(np.intp)
    frac = f - i
    frac[i < 0] = 0.0
    i[i < 0] = 0
    last = i >= n_src - 1
    frac[last] = 0.0
    i[last] = n_src - 1
    w1 = np.rint(frac * 2048.0).astype(np.int64)
    return i, w1


def _resize_bilinear_np(image: NDArray[np.uint8], *, width: int, height: int) -> NDArray[np.uint8]:
    h0, w0 = image.shape[:2]
    xi, wx = _coeffs(w0, width)
    yi, wy = _coeffs(h0, height)
    xi1 = np.minimum(xi + 1, w0 - 1)
    yi1 = np.minimum(yi + 1, h0 - 1)
    # Gather the rows first (cheaper when shrinking); no intermediate rounding, so the
    # order of the passes does not change the result. Max 255 * 2^22 fits in int32.
    wx0, wx1 = (2048 - wx).astype(np.int32)[None, :, None], wx.astype(np.int32)[None, :, None]
    wy0, wy1 = (2048 - wy).astype(np.int32)[:, None, None], wy.astype(np.int32)[:, None, None]
    top = image[yi].astype(np.int32)
    bot = image[yi1].astype(np.int32)
    acc = (top[:, xi] * wx0 + top[:, xi1] * wx1) * wy0 + (
        bot[:, xi] * wx0 + bot[:, xi1] * wx1
    ) * wy1
    out = (acc + (1 << 21)) >> 22
    return np.clip(out, 0, 255).astype(np.uint8)  # type: ignore[no-any-return]


def letterbox(
    image: NDArray[np.uint8], *, imgsz: int | tuple[int, int], stride: int = 32, auto: bool = False
) -> tuple[NDArray[np.uint8], Letterbox]:
    """Resize keeping the aspect ratio and pad with grey 114.

    Parameters
    ----------
    image
        H x W x 3 uint8.
    imgsz
        Target size (square int, or (h, w)).
    stride
        The network's largest stride.
    auto
        Pad only to the next multiple of ``stride`` (rectangular input, what Ultralytics
        does for dynamic-shape models); otherwise pad to the full ``imgsz``.
    """
    h0, w0 = image.shape[:2]
    th, tw = (imgsz, imgsz) if isinstance(imgsz, int) else imgsz
    r = min(th / h0, tw / w0)
    new_w, new_h = max(round(w0 * r), 1), max(round(h0 * r), 1)
    dw, dh = tw - new_w, th - new_h
    if auto:
        dw, dh = dw % stride, dh % stride
    dwf, dhf = dw / 2, dh / 2
    top, bottom = round(dhf - 0.1), round(dhf + 0.1)
    left, right = round(dwf - 0.1), round(dwf + 0.1)
    resized = resize_bilinear(image, width=new_w, height=new_h)
    if top == bottom == left == right == 0:
        out = resized  # a native 640 x 512 frame needs neither resize nor pad: no copy
    else:
        out = np.full(
            (new_h + top + bottom, new_w + left + right, image.shape[2]), PAD_VALUE, np.uint8
        )
        out[top : top + new_h, left : left + new_w] = resized
    info = Letterbox(
        orig_hw=(h0, w0),
        input_hw=(out.shape[0], out.shape[1]),
        gain_x=new_w / w0,
        gain_y=new_h / h0,
        pad_x=round((out.shape[1] - new_w) / 2 - 0.1),
        pad_y=round((out.shape[0] - new_h) / 2 - 0.1),
    )
    return out, info


def to_nchw(
    images: list[NDArray[np.uint8]], *, out: NDArray[np.float32] | None = None
) -> NDArray[np.float32]:
    """Stack RGB HWC uint8 images into an N x 3 x H x W float32 batch in [0, 1].

    One pass per image: each is read once through a transposed view and written scaled
    into the batch (``out`` when its shape fits, so a caller can reuse one buffer).
    """
    n, (h, w, c) = len(images), images[0].shape
    if out is None or out.shape != (n, c, h, w) or out.dtype != np.float32:
        out = np.empty((n, c, h, w), np.float32)
    for i, im in enumerate(images):
        np.divide(im.transpose(2, 0, 1), np.float32(255.0), out=out[i], casting="unsafe")
    return out
