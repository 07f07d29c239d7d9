"""Pictures for reports and for looking at intermediate results: contact sheets of
images with titles, masks overlaid on frames, PNG writing.

Images are OpenCV's: (H, W) grey or (H, W, 3) BGR uint8.  Boolean masks show as white on
black; float images are taken as 0..1 when their maximum is at most 1, else as grey
levels.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from ..errors import MocapError

__all__ = ["ReportError", "as_bgr", "contact_sheet", "overlay_mask", "save_png"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_PAD = 4           # pixels between cells
_BACKGROUND = 32   # grey level between cells


class ReportError(MocapError):
    """A report picture cannot be made or written."""


def as_bgr(image) -> np.ndarray:
    """Any image (bool mask, grey, BGR, BGRA, float) as an (H, W, 3) uint8 BGR copy."""
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
        raise ReportError(f"cannot show an array of shape {arr.shape} as an image; "
                          "expected (H, W), (H, W, 3) or (H, W, 4)")
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8) * 255
    elif arr.dtype == np.uint16:
        arr = (arr >> 8).astype(np.uint8)
    elif arr.dtype != np.uint8:
        f = np.nan_to_num(arr.astype(np.float32))
        if f.size and f.max() <= 1.0:
            f = f * 255.0
        arr = np.clip(np.rint(f), 0, 255).astype(np.uint8)
    if arr.ndim == 2:
        return cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR)
    if arr.shape[2] == 4:
        return cv2.cvtColor(arr, cv2.COLOR_BGRA2BGR)
    return arr.copy()


def contact_sheet(images: Sequence, titles: Sequence[str] | None = None, cols: int = 4,
                  cell_width: int | None = None) -> np.ndarray:
    """Tile images into one picture, row by row, each under its title.

    Parameters
    ----------
    images : sequence of arrays
        Images of any sizes and channel counts (see :func:`as_bgr`).
    titles : sequence of str, optional
        One per image, drawn in a band above it (cv2.putText).
    cols : int
        Cells per row.
    cell_width : int, optional
        Width (pixels) every image is scaled to, keeping its aspect ratio.  Default:
        no scaling, and the cells are as wide as the widest image (narrower images sit at
        the cell's left, shorter ones at its top).

    Returns
    -------
    sheet : (H, W, 3) uint8
        Cell ``i`` is at row ``r = i // cols``, column ``c = i % cols``; its image's
        top-left corner sits at ``x = 4 + c * (cell_w + 4)``,
        ``y = 4 + r * (band + cell_h + 4) + band``, where ``cell_w`` / ``cell_h`` are the
        widest / tallest (scaled) image and ``band`` the title band's height (22 pixels
        for cells at least 200 wide, else 16; 0 without titles).  Padding is grey 32.
    """
    imgs = [as_bgr(im) for im in images]
    if not imgs:
        raise ReportError("contact_sheet needs at least one image")
    if titles is not None and len(titles) != len(imgs):
        raise ReportError(f"{len(titles)} titles for {len(imgs)} images")
    cols = max(1, min(int(cols), len(imgs)))
    if cell_width is not None:
        cw = max(1, int(cell_width))
        scaled = []
        for im in imgs:
            h, w = im.shape[:2]
            nh = max(1, int(round(h * cw / w)))
            interp = cv2.INTER_AREA if cw < w else cv2.INTER_LINEAR
            scaled.append(cv2.resize(im, (cw, nh), interpolation=interp))
        imgs = scaled
    else:
        cw = max(im.shape[1] for im in imgs)
    ch = max(im.shape[0] for im in imgs)
    band = _title_band(cw) if titles is not None else 0
    rows = (len(imgs) + cols - 1) // cols
    sheet = np.full((_PAD + rows * (ch + band + _PAD), _PAD + cols * (cw + _PAD), 3),
                    _BACKGROUND, np.uint8)
    for i, im in enumerate(imgs):
        r, c = divmod(i, cols)
        x = _PAD + c * (cw + _PAD)
        y = _PAD + r * (ch + band + _PAD)
        if titles is not None:
            sheet[y:y + band, x:x + cw] = 0
            _put_title(sheet, str(titles[i]), x, y, cw, band)
        h, w = im.shape[:2]
        sheet[y + band:y + band + h, x:x + w] = im
    return sheet


def _title_band(cell_w: int) -> int:
    return 22 if cell_w >= 200 else 16


def _put_title(sheet, text, x, y, cell_w, band):
    scale = 0.5 if band >= 22 else 0.35
    # shorten the text until it fits the cell
    while len(text) > 1:
        (tw, _), _ = cv2.getTextSize(text, _FONT, scale, 1)
        if tw <= cell_w - 6:
            break
        text = text[:-2] + "~"
    base = y + band - max(4, band // 4)
    cell = sheet[y:y + band, x:x + cell_w]  # draw in the cell only
    cv2.putText(cell, text, (3, base - y), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def overlay_mask(image, mask, colour=(0, 255, 0), alpha: float = 0.5) -> np.ndarray:
    """``image`` (as BGR) with ``colour`` blended in where ``mask`` is set.

    Parameters
    ----------
    image : (H, W[, C]) array
    mask : (H, W) bool array
    colour : (b, g, r) ints 0-255
    alpha : float in [0, 1]
        Weight of the colour: 0 leaves the image, 1 paints the colour.

    Returns
    -------
    (H, W, 3) uint8: ``(1 - alpha) * image + alpha * colour`` on the mask, the image
    elsewhere.
    """
    out = as_bgr(image)
    m = np.asarray(mask, bool)
    if m.shape != out.shape[:2]:
        raise ReportError(f"mask is {m.shape[1]}x{m.shape[0]} but the image is "
                          f"{out.shape[1]}x{out.shape[0]}")
    a = float(np.clip(alpha, 0.0, 1.0))
    col = np.asarray(colour, np.float32).reshape(1, 3)
    px = out[m].astype(np.float32)
    out[m] = np.clip(np.rint((1 - a) * px + a * col), 0, 255).astype(np.uint8)
    return out


def save_png(path, image) -> Path:
    """Write ``image`` as a PNG at ``path`` (".png" appended if missing), creating the
    parent folders.

    Returns
    -------
    The path written.

    Raises
    ------
    ReportError
        The folder cannot be made or OpenCV cannot write the file.
    """
    p = Path(os.fspath(path))
    if p.suffix.lower() != ".png":
        p = p.with_name(p.name + ".png")
    arr = np.asarray(image)
    plain = arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (1, 3, 4))
    if arr.dtype != np.uint8 or not plain:
        arr = as_bgr(arr)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"cannot create folder '{p.parent}' for '{p.name}': {exc}") from None
    try:
        ok = cv2.imwrite(str(p), arr)
    except cv2.error as exc:
        raise ReportError(f"cannot write '{p}': {exc}") from None
    if not ok:
        raise ReportError(f"cannot write '{p}': check that the folder is writable and the "
                          "disk not full")
    return p
