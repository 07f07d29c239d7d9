"""Contact sheets, mask overlays and PNG writing (mocap.core.io.images)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.core.errors import MocapError
from mocap.core.io.images import ReportError, as_bgr, contact_sheet, overlay_mask, save_png

PAD = 4


def _images():
    a = np.full((40, 60, 3), (10, 20, 30), np.uint8)   # colour
    b = np.full((30, 50), 200, np.uint8)                # grey, smaller
    c = np.zeros((20, 60), bool)                        # mask
    c[5:10, 5:50] = True
    d = np.full((40, 60, 4), (1, 2, 3, 255), np.uint8)  # BGRA
    e = np.full((10, 20), 0.5, np.float32)              # float 0..1
    return [a, b, c, d, e]


def test_tiles_are_placed_row_by_row_without_titles():
    imgs = _images()
    sheet = contact_sheet(imgs, cols=3)
    cw, ch = 60, 40  # widest, tallest
    assert sheet.shape == (PAD + 2 * (ch + PAD), PAD + 3 * (cw + PAD), 3)
    assert sheet.dtype == np.uint8

    def cell(i):
        r, c = divmod(i, 3)
        return PAD + r * (ch + PAD), PAD + c * (cw + PAD)

    y, x = cell(0)
    assert (sheet[y:y + 40, x:x + 60] == (10, 20, 30)).all()
    y, x = cell(1)
    assert (sheet[y:y + 30, x:x + 50] == 200).all()
    assert (sheet[y + 30:y + ch, x:x + cw] == 32).all()   # the rest of the cell: padding
    y, x = cell(2)
    assert (sheet[y + 5:y + 10, x + 5:x + 50] == 255).all() and sheet[y, x].max() == 0
    y, x = cell(3)
    assert (sheet[y:y + 40, x:x + 60] == (1, 2, 3)).all()
    y, x = cell(4)
    assert (sheet[y:y + 10, x:x + 20] == 128).all()        # 0.5 -> 128 (rounded 127.5)
    y, x = cell(5)
    assert (sheet[y:y + ch, x:x + cw] == 32).all()         # no sixth image


def test_titles_are_drawn_in_their_band_and_cells_scaled():
    imgs = _images()
    sheet = contact_sheet(imgs, titles=["one", "two", "", "four", "five"], cols=2,
                          cell_width=120)
    # every image scaled to 120 wide: a (40x60) -> 80 high; tallest b (30x50) -> 72, c 40
    band = 16  # cells narrower than 200 px get a 16 px title band
    ch = 80
    assert sheet.shape == (PAD + 3 * (ch + band + PAD), PAD + 2 * (120 + PAD), 3)
    for i, title in enumerate(["one", "two", "", "four", "five"]):
        r, c = divmod(i, 2)
        y, x = PAD + r * (ch + band + PAD), PAD + c * (120 + PAD)
        strip = sheet[y:y + band, x:x + 120]
        if title:
            assert strip.max() > 128          # white text drawn in the band
        else:
            assert strip.max() == 0           # an empty title leaves the band black
    y, x = PAD + band, PAD
    assert (sheet[y:y + 80, x:x + 120] == (10, 20, 30)).all()  # a, scaled, under its title


def test_contact_sheet_rejects_bad_input():
    with pytest.raises(ReportError):
        contact_sheet([])
    with pytest.raises(ReportError, match="2 titles for 1 images"):
        contact_sheet([np.zeros((4, 4), np.uint8)], titles=["a", "b"])
    with pytest.raises(ReportError):
        as_bgr(np.zeros((4, 4, 2), np.uint8))


def test_overlay_colour_where_the_mask_is_set():
    img = np.full((20, 30), 100, np.uint8)
    mask = np.zeros((20, 30), bool)
    mask[5:10, 10:20] = True
    out = overlay_mask(img, mask, colour=(0, 0, 255), alpha=0.5)
    assert out.shape == (20, 30, 3)
    assert (out[mask] == (50, 50, 178)).all()   # 0.5 * 100 + 0.5 * (0, 0, 255), rounded
    assert (out[~mask] == 100).all()
    full = overlay_mask(img, mask, colour=(0, 255, 0), alpha=1.0)
    assert (full[mask] == (0, 255, 0)).all()
    assert (img == 100).all()                   # the input is left alone
    with pytest.raises(ReportError, match="mask is 3x3"):
        overlay_mask(img, np.zeros((3, 3), bool))


def test_save_png_creates_folders_and_round_trips(tmp_path):
    img = np.random.default_rng(0).integers(0, 255, (12, 17, 3), dtype=np.uint8)
    path = save_png(tmp_path / "a" / "b" / "sheet.png", img)
    assert path.exists() and path.parent.name == "b"
    assert np.array_equal(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), img)
    mask_path = save_png(tmp_path / "mask", np.eye(5, dtype=bool))
    assert mask_path.suffix == ".png"
    assert cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE).max() == 255


def test_save_png_failure_is_a_mocap_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(MocapError, match="cannot create folder"):
        save_png(blocker / "x.png", np.zeros((4, 4), np.uint8))
