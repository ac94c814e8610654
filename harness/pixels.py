"""Image buffers as the renderer and cameras give them, converted for OpenCV without
needless copies: the detector's gray image and the video's BGR frames both start
here."""

from __future__ import annotations

import numpy as np


def rgba_parent(image: np.ndarray) -> np.ndarray | None:
    """The (h, w, 4) view over the same pixels when ``image`` is the RGB part of an
    RGBA buffer (what the PyBullet renderer returns: ``rgba[:, :, :3]``), else None.
    OpenCV copies such a 3-channel view with a 4-byte pixel stride before converting
    it, so the RGBA pixels are converted directly."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or image.strides[1:] != (4, 1):
        return None
    base = image.base
    if (type(base) is np.ndarray and base.shape == image.shape[:2] + (4,) and base.strides == image.strides
            and base.dtype == np.uint8 and base.ctypes.data == image.ctypes.data):
        # the renderer's own case: the whole RGBA buffer is the view's base
        view = base.view()
        view.flags.writeable = False
        return view
    root = image
    while isinstance(root.base, np.ndarray):
        root = root.base
    if not (root.flags.c_contiguous and root.dtype == np.uint8):
        return None
    lo = image.__array_interface__["data"][0]
    h, w = image.shape[:2]
    end = lo + (h - 1) * image.strides[0] + 4 * w if h and w else lo
    r0 = root.__array_interface__["data"][0]
    if image.strides[0] < 4 * w or lo < r0 or end > r0 + root.nbytes:
        return None
    # the view itself, on the root's buffer (as_strided builds the same through a
    # Python-level wrapper: most of this function's cost)
    view = np.ndarray((h, w, 4), np.uint8, root, lo - r0, (image.strides[0], 4, 1))
    view.flags.writeable = False
    return view


def to_gray(cv2, image: np.ndarray) -> np.ndarray:
    """RGB (or the RGB part of RGBA) → 8-bit gray; OpenCV's RGB2GRAY and RGBA2GRAY
    weigh R, G, B with the same fixed-point coefficients (the alpha byte is unused)."""
    if image.ndim != 3:
        return image
    rgba = rgba_parent(image)
    if rgba is not None:
        return cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY)
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def to_bgr(cv2, image: np.ndarray) -> np.ndarray:
    """RGB (or the RGB part of RGBA) → a new contiguous BGR image, OpenCV's channel
    order. From the renderer's RGBA buffer directly: OpenCV's channel shuffle reads
    the 4-byte stride as it is, and numpy's copy of the reversed, strided view costs
    many times more."""
    rgba = rgba_parent(image)
    if rgba is not None:
        return cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)
