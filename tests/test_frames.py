"""Image access (:mod:`dic.frames`): windows of tiled/striped (Big)TIFF, PNG/JPEG, one colour and bit-depth
rule for every format, frame lists, tiled writing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

from dic.frames import frame_list, natural_key, open_frame, read_image, write_tiled_tiff
from dic.sequence import read_frame
from synthetic.scene import make_scene


@pytest.fixture(scope="module")
def grey16() -> np.ndarray:
    rng = np.random.default_rng(12)
    return rng.integers(0, 65536, size=(700, 910), dtype=np.uint16)  # non-square, not a tile multiple


TIFF_LAYOUTS = {
    "tiled-zlib-bigtiff": dict(tile=(128, 128), compression="zlib", bigtiff=True),
    "tiled-raw": dict(tile=(64, 128)),
    "strips-lzw": dict(rowsperstrip=50, compression="lzw"),
    "strips-raw": dict(rowsperstrip=64),
    "contiguous": dict(),
}


@pytest.mark.parametrize("layout", sorted(TIFF_LAYOUTS))
def test_tiff_window_equals_full_read(tmp_path, grey16, layout):
    path = tmp_path / f"{layout}.tif"
    tifffile.imwrite(path, grey16, **TIFF_LAYOUTS[layout])
    with open_frame(path) as reader:
        assert reader.shape == grey16.shape
        assert reader.dtype == np.uint16
        full = reader.read_full()
        assert full.dtype == np.uint16
        np.testing.assert_array_equal(full, grey16)
        for r0, r1, c0, c1 in [
            (33, 517, 101, 877),
            (0, 1, 0, 910),
            (699, 700, 909, 910),
            (128, 256, 128, 256),
        ]:
            np.testing.assert_array_equal(reader.read(r0, r1, c0, c1), full[r0:r1, c0:c1])
        # outside the frame: clipped, or filled when asked
        assert reader.read(-10, 5, 900, 950).shape == (5, 10)
        win = reader.read(-5, 10, 905, 915, fill=7)
        assert win.shape == (15, 10)
        np.testing.assert_array_equal(win[5:, :5], grey16[0:10, 905:910])
        assert (win[:5] == 7).all() and (win[:, 5:] == 7).all()
        expected_mode = "memmap" if layout in ("contiguous", "strips-raw") else "segments"
        assert reader.mode == expected_mode


def test_tiled_bigtiff_from_tile_iterator(tmp_path, grey16):
    tile = 128
    rows, cols = grey16.shape

    def tiles():
        for r in range(0, rows, tile):
            for c in range(0, cols, tile):
                yield grey16[r : r + tile, c : c + tile]  # edge tiles are smaller

    path = write_tiled_tiff(
        tmp_path / "it.tif", grey16.shape, tiles(), dtype=np.uint16, tile=tile, compression="zlib"
    )
    with tifffile.TiffFile(path) as tif:
        assert tif.is_bigtiff and tif.pages.first.is_tiled
    with open_frame(path) as reader:
        np.testing.assert_array_equal(reader.read(50, 650, 77, 901), grey16[50:650, 77:901])
        np.testing.assert_array_equal(reader.read_full(), grey16)


def test_downsample_is_block_mean(tmp_path, grey16):
    path = tmp_path / "d.tif"
    tifffile.imwrite(path, grey16, tile=(128, 128), compression="zlib")
    with open_frame(path) as reader:
        d = reader.downsample(4, band_rows=64)
    assert d.shape == (175, 227) and d.dtype == np.uint16
    ref = grey16[:700, :908].reshape(175, 4, 227, 4).astype(np.float64).mean(axis=(1, 3))
    assert np.abs(d - ref).max() <= 0.5 + 1e-9


def test_rgb_to_grey_luma_and_channel(tmp_path):
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, size=(90, 130, 3), dtype=np.uint8)
    luma = np.clip(np.rint(rgb @ np.array([0.299, 0.587, 0.114])), 0, 255).astype(np.uint8)
    for name, kw in {
        "contig": dict(tile=(32, 32)),
        "separate": dict(tile=(32, 32), planarconfig="separate"),
    }.items():
        path = tmp_path / f"{name}.tif"
        data = rgb.transpose(2, 0, 1) if name == "separate" else rgb
        tifffile.imwrite(path, data, photometric="rgb", compression="zlib", **kw)
        with open_frame(path) as reader:
            np.testing.assert_array_equal(reader.read_full(), luma)
        with open_frame(path, channel=2) as reader:
            np.testing.assert_array_equal(reader.read(10, 40, 20, 90), rgb[10:40, 20:90, 2])
    png = tmp_path / "x.png"
    cv2.imwrite(str(png), rgb[..., ::-1])
    with open_frame(png) as reader:  # one rule for every format: the PNG reads as the TIFF does
        assert reader.mode == "array" and reader.shape == (90, 130)
        np.testing.assert_array_equal(reader.read_full(), luma)
    with open_frame(png, channel=0) as reader:
        np.testing.assert_array_equal(reader.read(5, 50, 7, 99), rgb[5:50, 7:99, 0])
    # RGBA: the alpha channel is ignored, in TIFF and PNG alike
    rgba = np.dstack([rgb, rng.integers(0, 256, size=(90, 130), dtype=np.uint8)])
    tifffile.imwrite(tmp_path / "a.tif", rgba, photometric="rgb", extrasamples=["unassalpha"])
    cv2.imwrite(str(tmp_path / "a.png"), rgba[..., [2, 1, 0, 3]])
    for name in ("a.tif", "a.png"):
        np.testing.assert_array_equal(read_image(tmp_path / name), luma, err_msg=name)


def test_bit_depth_is_kept_and_whole_images_read_through_the_same_reader(tmp_path):
    rng = np.random.default_rng(4)
    grey16 = rng.integers(0, 65536, size=(40, 70), dtype=np.uint16)
    rgb16 = rng.integers(0, 65536, size=(40, 70, 3), dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "g16.png"), grey16)
    cv2.imwrite(str(tmp_path / "c16.png"), rgb16[..., ::-1])
    tifffile.imwrite(tmp_path / "g16.tif", grey16)
    tifffile.imwrite(tmp_path / "f32.tif", grey16.astype(np.float32) / 7.0)
    luma16 = np.clip(np.rint(rgb16 @ np.array([0.299, 0.587, 0.114])), 0, 65535).astype(np.uint16)
    for name, want in (("g16.png", grey16), ("g16.tif", grey16), ("c16.png", luma16),
                       ("f32.tif", grey16.astype(np.float32) / 7.0)):
        got = read_image(tmp_path / name)
        assert got.dtype == want.dtype, name
        np.testing.assert_array_equal(got, want, err_msg=name)
    # the sequences read files the same way (colour made grey, depth kept)
    w = read_frame(str(tmp_path / "c16.png"))
    np.testing.assert_array_equal(w.image, luma16)
    with pytest.raises(FileNotFoundError):
        read_image(tmp_path / "missing.png")
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(ValueError, match="junk.png"):
        read_image(tmp_path / "junk.png")


def test_jpeg_and_array_frames(tmp_path):
    img = np.tile(np.arange(200, dtype=np.uint8), (50, 1))
    jpg = tmp_path / "a.jpg"
    cv2.imwrite(str(jpg), img, [cv2.IMWRITE_JPEG_QUALITY, 98])
    with open_frame(jpg) as reader:
        assert reader.shape == (50, 200) and reader.dtype == np.uint8
        assert np.abs(reader.read(10, 20, 30, 40).astype(int) - img[10:20, 30:40]).max() <= 3
    reader = open_frame(img)
    np.testing.assert_array_equal(reader.read(0, 50, 150, 260, fill=0)[:, :50], img[:, 150:200])


def test_frame_list_natural_sort(tmp_path):
    names = ["img10.tif", "img2.tif", "img1.tif", "IMG3.png", "notes.txt"]
    for n in names:
        (tmp_path / n).write_bytes(b"x")
    got = [p.name for p in frame_list(tmp_path)]
    assert got == ["img1.tif", "img2.tif", "IMG3.png", "img10.tif"]
    assert [p.name for p in frame_list(str(tmp_path / "img*.tif"))] == ["img1.tif", "img2.tif", "img10.tif"]
    explicit = [tmp_path / "img10.tif", tmp_path / "img2.tif"]
    assert frame_list(explicit) == explicit  # explicit order kept...
    assert frame_list(explicit, sort=True) == explicit[::-1]  # ...unless asked
    assert sorted(["a10b2", "a2b10", "a2b9"], key=natural_key) == ["a2b9", "a2b10", "a10b2"]
    with pytest.raises(FileNotFoundError):
        frame_list(tmp_path / "none*.tif")
    with pytest.raises(FileNotFoundError):
        frame_list([tmp_path / "missing.tif"])


def test_scene_write_equals_render(tmp_path):
    scene = make_scene(px_per_mm=3.0, box_mm=(110.0, 80.0), n_steps=2, seed=5)
    frame = scene.render(2)
    path = scene.write(2, tmp_path / "f2.tif", tile=128, compression="zlib")
    with tifffile.TiffFile(path) as tif:
        page = tif.pages.first
        assert tif.is_bigtiff and page.is_tiled and page.dtype == np.uint8
    with open_frame(path) as reader:
        np.testing.assert_array_equal(reader.read_full(), frame)
        np.testing.assert_array_equal(reader.read(60, 200, 35, 301), frame[60:200, 35:301])
