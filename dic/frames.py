"""Image access: every frame, image pair and ROI of the project is read here, by windows.

A 25 000 x 20 000 px scanner frame is 500 Mpx; nothing in the project needs it whole. :class:`FrameReader`
returns any window ``[r0:r1, c0:c1]`` of a frame; :func:`read_image` reads a whole (small) image through
the same reader. One code path per storage, chosen when the file is opened:

- **TIFF / BigTIFF**, contiguous and uncompressed: a read-only ``numpy.memmap`` of the pixel data
  (``tifffile.memmap``);
- **TIFF / BigTIFF**, tiled or striped, compressed or not: only the tiles/strips that overlap the window are
  read from the file and decoded with ``TiffPage.decode`` (tifffile + imagecodecs), with a small LRU cache
  of decoded segments;
- **PNG / JPEG / BMP** (anything OpenCV decodes): OpenCV cannot decode part of such a file, so the whole
  image is decoded once and windows are slices of it. Use TIFF for huge frames;
- an in-memory array.

Every window comes out of :meth:`FrameReader.read_samples` (the raw samples of the storage: the one place a
faster store, e.g. a chunked cache of a striped-compressed TIFF, plugs in) and then goes through one rule:

- **Bit depth**: pixels keep the type they are stored in (uint8 and uint16 scans, or whatever integer or
  float type a TIFF holds); nothing is rescaled. Conversion to float64 happens per ROI, in the engine.
- **Colour**: grey stays grey; RGB(A) becomes grey by the ITU-R BT.601 luma ``0.299 R + 0.587 G + 0.114 B``
  (rounded, in the same integer type), or one channel with ``channel=`` (0 = R, 1 = G, 2 = B); an alpha
  channel is ignored, a grey + alpha image keeps its grey. (OpenCV decodes colour as BGR; it is put back in
  RGB order before the rule applies, so a PNG and a TIFF of the same picture read the same.)

Coordinates follow DESIGN.md: rows are ``y``, columns are ``x``.
"""

from __future__ import annotations

import glob as _glob
import logging
import os
import re
import threading
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np
import tifffile

__all__ = [
    "IMAGE_SUFFIXES",
    "FrameReader",
    "open_frame",
    "ThreadReaders",
    "read_image",
    "frame_list",
    "natural_key",
    "write_tiled_tiff",
    "chunked_copy",
    "striped_compressed",
    "downsampled_shape",
    "to_grey",
]

logger = logging.getLogger(__name__)

#: file name suffixes taken as frames when a folder is listed
IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp")
_TIFF_SUFFIXES = (".tif", ".tiff", ".btf", ".tf8")
_LUMA = np.array([0.299, 0.587, 0.114])


# ------------------------------------------------------------------------------------------------ frame lists
def natural_key(name: str | os.PathLike) -> list:
    """Sort key putting ``img2`` before ``img10``: digit runs compare as integers, the rest case-folded."""
    parts = re.split(r"(\d+)", str(name))
    return [int(p) if p.isdigit() else p.casefold() for p in parts]


def frame_list(
    source: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    sort: bool | None = None,
    suffixes: Sequence[str] = IMAGE_SUFFIXES,
) -> list[Path]:
    """The frames of a sequence, as paths.

    Parameters
    ----------
    source : path, glob pattern or sequence of paths
        A folder (every file in it whose suffix is in ``suffixes``), a glob pattern (``"run/img_*.tif"``)
        or explicit paths.
    sort : bool or None
        Sort naturally (:func:`natural_key`, so ``img2`` comes before ``img10``). ``None`` (default): sort a
        folder or a glob, keep explicit paths in the order given.
    suffixes : sequence of str
        Suffixes (case-insensitive) of the files a folder listing keeps.

    Returns
    -------
    list of Path

    Raises
    ------
    FileNotFoundError
        When the folder, the pattern or one of the explicit paths gives no existing file.
    """
    if isinstance(source, (str, os.PathLike)):
        text = os.fspath(source)
        path = Path(text)
        if path.is_dir():
            wanted = {s.lower() for s in suffixes}
            paths = [p for p in path.iterdir() if p.is_file() and p.suffix.lower() in wanted]
            where = f"folder {text!r}"
        elif any(ch in text for ch in "*?["):
            paths = [Path(p) for p in _glob.glob(text) if Path(p).is_file()]
            where = f"pattern {text!r}"
        else:
            paths = [path]
            where = f"path {text!r}"
        explicit = False
    else:
        paths = [Path(p) for p in source]
        where = "the explicit list"
        explicit = True
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"no such frame file(s): {', '.join(map(str, missing[:5]))}")
    if not paths:
        raise FileNotFoundError(f"no frames found in {where}")
    if sort or (sort is None and not explicit):
        paths = sorted(paths, key=natural_key)
    return paths


# ------------------------------------------------------------------------------------------------- the reader
def downsampled_shape(shape: tuple[int, int], factor: int) -> tuple[int, int]:
    """Shape of the ``factor`` x ``factor`` block mean of an image of ``shape`` (partial blocks dropped)."""
    return int(shape[0]) // int(factor), int(shape[1]) // int(factor)


def to_grey(block: np.ndarray, channel: int | None = None) -> np.ndarray:
    """``(h, w)`` or ``(h, w, samples)`` samples (RGB order) -> ``(h, w)`` grey in the same dtype, by the rule
    of the module docstring."""
    if block.ndim == 2:
        return block
    if channel is not None:
        return np.ascontiguousarray(block[..., channel])
    if block.shape[-1] == 1:
        return np.ascontiguousarray(block[..., 0])
    if block.shape[-1] == 2:  # grey + alpha
        return np.ascontiguousarray(block[..., 0])
    grey = block[..., :3] @ _LUMA
    if block.dtype.kind in "ui":
        info = np.iinfo(block.dtype)
        grey = np.clip(np.rint(grey), info.min, info.max)
    return grey.astype(block.dtype)


class FrameReader:
    """Read windows of one frame without loading the rest of it.

    Use :func:`open_frame` to make one (it also accepts an in-memory array). The reader is a context
    manager; :meth:`close` releases the file.

    Attributes
    ----------
    path : Path or None
        The file (None for an in-memory array).
    shape : (int, int)
        ``(rows, cols)`` of the grey frame.
    dtype : numpy.dtype
        Pixel type of the windows returned (uint8 or uint16 for image files).
    mode : str
        How windows are read: ``"memmap"``, ``"segments"`` (tiles/strips) or ``"array"`` (decoded whole).
    """

    def __init__(
        self,
        path: Path | None,
        *,
        array: np.ndarray | None = None,
        channel: int | None = None,
        cache_bytes: int = 64 * 2**20,
    ) -> None:
        self.path = path
        self.channel = channel
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_bytes = int(cache_bytes)
        self._cached = 0
        self._tif: tifffile.TiffFile | None = None
        self._data: np.ndarray | None = None
        if array is not None:
            self._data = np.asarray(array)
            self.mode = "array"
        elif path is not None and path.suffix.lower() in _TIFF_SUFFIXES:
            self._open_tiff(path)
        else:
            img = cv2.imread(os.fspath(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise OSError(f"cannot read image {path}")
            if img.ndim == 3 and img.shape[-1] >= 3:  # OpenCV decodes BGR(A): back to RGB(A)
                img[..., :3] = img[..., 2::-1].copy()
            self._data = to_grey(img, channel)  # decoded whole anyway: converted once
            self.mode = "array"
        if self._data is not None:
            if self._data.ndim not in (2, 3):
                raise ValueError(f"frame must be 2-D (or 2-D x samples), got shape {self._data.shape}")
            self.shape = (int(self._data.shape[0]), int(self._data.shape[1]))
            self.dtype = self._data.dtype

    # -- TIFF
    def _open_tiff(self, path: Path) -> None:
        tif = tifffile.TiffFile(path)
        page = tif.pages.first
        if page.ndim not in (2, 3) or getattr(page, "imagedepth", 1) != 1:
            tif.close()
            raise ValueError(f"{path}: expected a 2-D grey or RGB page, got shape {page.shape}")
        self.shape = (int(page.imagelength), int(page.imagewidth))
        self.dtype = np.dtype(page.dtype)
        self._tif = tif
        self._page = page
        if page.is_memmappable:
            self._data = tifffile.memmap(os.fspath(path), mode="r")
            self.mode = "memmap"
            return
        self.mode = "segments"
        self._samples = int(page.samplesperpixel)
        self._separate = self._samples > 1 and int(page.planarconfig) == 2
        if page.is_tiled:
            self._seg_h, self._seg_w = int(page.tilelength), int(page.tilewidth)
        else:
            self._seg_h, self._seg_w = int(min(page.rowsperstrip, self.shape[0])), self.shape[1]
        self._seg_rows = -(-self.shape[0] // self._seg_h)
        self._seg_cols = -(-self.shape[1] // self._seg_w)
        if self._seg_h * self._seg_w > 64 * 2**20:
            logger.warning(
                "%s: segments of %d x %d px; windows will decode much more than they return",
                path,
                self._seg_h,
                self._seg_w,
            )

    def _segment(self, index: int) -> np.ndarray:
        """Decoded segment ``index`` as ``(length, width, samples)``, through the LRU cache."""
        hit = self._cache.get(index)
        if hit is not None:
            self._cache.move_to_end(index)
            return hit
        page = self._page
        fh = self._tif.filehandle
        fh.seek(page.dataoffsets[index])
        raw = fh.read(page.databytecounts[index])
        seg, _, _ = page.decode(raw, index, jpegtables=page.jpegtables)
        seg = np.asarray(seg).reshape(seg.shape[-3], seg.shape[-2], seg.shape[-1])
        self._cache[index] = seg
        self._cached += seg.nbytes
        while self._cached > self._cache_bytes and len(self._cache) > 1:
            _, old = self._cache.popitem(last=False)
            self._cached -= old.nbytes
        return seg

    def _read_segments(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        nsamp = 1 if self._separate else self._samples
        planes = self._samples if self._separate else 1
        out = np.empty((r1 - r0, c1 - c0, self._samples), dtype=self.dtype)
        per_plane = self._seg_rows * self._seg_cols
        for sr in range(r0 // self._seg_h, (r1 - 1) // self._seg_h + 1):
            for sc in range(c0 // self._seg_w, (c1 - 1) // self._seg_w + 1):
                y0, x0 = sr * self._seg_h, sc * self._seg_w
                a0, a1 = max(r0, y0), min(r1, y0 + self._seg_h)
                b0, b1 = max(c0, x0), min(c1, x0 + self._seg_w)
                for plane in range(planes):
                    seg = self._segment(plane * per_plane + sr * self._seg_cols + sc)
                    part = seg[a0 - y0 : a1 - y0, b0 - x0 : b1 - x0, :nsamp]
                    if self._separate:
                        out[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0, plane] = part[..., 0]
                    else:
                        out[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0, :] = part
        return out

    # -- public
    def read_samples(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """The stored samples of the window ``[r0:r1, c0:c1]``, which must lie inside the frame.

        Returns ``(r1 - r0, c1 - c0)`` or ``(r1 - r0, c1 - c0, samples)`` in the stored dtype, before the
        colour rule, a new array (it stays valid once the reader is closed): the only place pixels come from the storage (memmap, decoded tiles/strips, decoded
        image), so that another store can replace it.
        """
        if self._data is not None:  # a copy: the window outlives the reader (and its memmap)
            return np.array(self._data[r0:r1, c0:c1])
        return self._read_segments(r0, r1, c0, c1)

    def read(self, r0: int, r1: int, c0: int, c1: int, *, fill: float | None = None) -> np.ndarray:
        """The grey window ``[r0:r1, c0:c1]`` of the frame, in the frame's dtype.

        Parameters
        ----------
        r0, r1, c0, c1 : int
            Half-open row and column ranges. Without ``fill`` they are clipped to the frame (the window
            returned is then smaller than asked); with ``fill`` the window has the size asked and the
            pixels outside the frame take that value.
        fill : float or None
            Value of pixels outside the frame.

        Returns
        -------
        ndarray of shape (r1 - r0, c1 - c0)
        """
        r0, r1, c0, c1 = (int(v) for v in (r0, r1, c0, c1))
        R0, R1 = max(r0, 0), min(r1, self.shape[0])
        C0, C1 = max(c0, 0), min(c1, self.shape[1])
        if R1 <= R0 or C1 <= C0:
            inner = np.empty((0, 0), dtype=self.dtype)
        else:
            inner = to_grey(self.read_samples(R0, R1, C0, C1), self.channel)
        if fill is None:
            return np.ascontiguousarray(inner)
        out = np.full((max(r1 - r0, 0), max(c1 - c0, 0)), fill, dtype=self.dtype)
        if inner.size:
            out[R0 - r0 : R1 - r0, C0 - c0 : C1 - c0] = inner
        return out

    def read_full(self) -> np.ndarray:
        """The whole grey frame (only for frames that fit in memory)."""
        return self.read(0, self.shape[0], 0, self.shape[1])

    def iter_bands(self, rows: int) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(r0, band)``: consecutive full-width bands of ``rows`` rows (the last may be shorter)."""
        for r0 in range(0, self.shape[0], int(rows)):
            yield r0, self.read(r0, min(r0 + int(rows), self.shape[0]), 0, self.shape[1])

    def downsample(self, factor: int, *, band_rows: int = 4096, window: tuple[int, int, int, int] | None = None
                   ) -> np.ndarray:
        """Block mean over ``factor`` x ``factor`` pixels, read band by band (``cv2.INTER_AREA``), of the
        whole frame or of ``window = (r0, r1, c0, c1)``.

        Coarse pixel ``[i, j]`` covers rows ``r0 + i*factor ... r0 + i*factor + factor - 1``, so its centre
        is at full-resolution ``x = c0 + factor * j + (factor - 1) / 2`` (same for ``y``; ``r0 = c0 = 0`` for
        the whole frame). Incomplete blocks at the right and bottom edges are dropped.

        Returns
        -------
        ndarray of shape (rows // factor, cols // factor), in the frame's dtype
        """
        f = int(factor)
        if f < 1:
            raise ValueError(f"factor={factor!r}: must be >= 1")
        r0w, r1w, c0, c1 = (0, self.shape[0], 0, self.shape[1]) if window is None else (int(v) for v in window)
        h, w = downsampled_shape((r1w - r0w, c1 - c0), f)
        if f == 1:
            return self.read_full() if window is None else self.read(r0w, r1w, c0, c1)
        out = np.empty((h, w), dtype=self.dtype)
        step = max(f, (int(band_rows) // f) * f)
        for r0 in range(0, h * f, step):
            r1 = min(r0 + step, h * f)
            band = self.read(r0w + r0, r0w + r1, c0, c0 + w * f)
            out[r0 // f : r1 // f] = cv2.resize(band, (w, (r1 - r0) // f), interpolation=cv2.INTER_AREA)
        return out

    def close(self) -> None:
        """Release the file and the segment cache."""
        self._cache.clear()
        self._cached = 0
        if self.mode == "memmap":
            mm = self._data
            self._data = None
            if mm is not None and getattr(mm, "_mmap", None) is not None:
                mm._mmap.close()
        if self._tif is not None:
            self._tif.close()
            self._tif = None

    def __enter__(self) -> FrameReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"FrameReader({self.path!s}, shape={self.shape}, dtype={self.dtype}, mode={self.mode!r})"


def check_pixels(reader: FrameReader, *, band_rows: int = 1024, samples: int = 32) -> None:
    """Refuse a frame whose pixels cannot be measured: non-finite values (float frames), or one value everywhere.

    Float frames are scanned whole, band by band, for NaN and infinities; every frame is then tested for a
    single grey value on ``samples`` short bands spread over its height (cheap for a 500 Mpx file), and only
    when those are all one value, on the whole frame.

    Raises
    ------
    ValueError
        Naming the file, the offending value and where it is.
    """
    name = reader.path if reader.path is not None else "frame (array)"
    if reader.dtype.kind in "fc":
        for r0, band in reader.iter_bands(band_rows):
            bad = ~np.isfinite(band)
            if bad.any():
                r, c = (int(v[0]) for v in np.nonzero(bad))
                raise ValueError(f"frame {name}: {int(bad.sum())} non-finite pixels in rows {r0}-{r0 + len(band) - 1} "
                                 f"(first {band[r, c]} at x={c}, y={r0 + r})")
    h = reader.shape[0]
    rows = sorted({int(r) for r in np.linspace(0, max(h - 4, 0), max(min(samples, h // 4), 1))})
    lo = hi = None
    for r in rows:
        band = reader.read(r, min(r + 4, h), 0, reader.shape[1])
        b_lo, b_hi = band.min(), band.max()
        lo = b_lo if lo is None else min(lo, b_lo)
        hi = b_hi if hi is None else max(hi, b_hi)
        if lo != hi:
            return
    for _, band in reader.iter_bands(band_rows):
        if band.min() != lo or band.max() != lo:
            return
    raise ValueError(f"frame {name}: every pixel has the value {lo} (a blank or failed capture)")


def open_frame(
    frame: str | os.PathLike | np.ndarray | FrameReader,
    *,
    channel: int | None = None,
    cache_bytes: int = 64 * 2**20,
) -> FrameReader:
    """A :class:`FrameReader` for a file path, an in-memory 2-D array, or an existing reader (returned as is).

    Parameters
    ----------
    frame : path, ndarray or FrameReader
        TIFF/BigTIFF, PNG, JPEG or BMP file; or an array ``(rows, cols)`` / ``(rows, cols, samples)``.
    channel : int or None
        Take this colour channel (0 = R, 1 = G, 2 = B) instead of the luma of RGB frames.
    cache_bytes : int
        Budget of the LRU cache of decoded TIFF tiles/strips.
    """
    if isinstance(frame, FrameReader):
        return frame
    if isinstance(frame, np.ndarray):
        return FrameReader(None, array=frame, channel=channel)
    path = Path(frame)
    if not path.is_file():
        raise FileNotFoundError(f"no such frame file: {path}")
    return FrameReader(path, channel=channel, cache_bytes=cache_bytes)


def read_image(
    source: str | os.PathLike | np.ndarray | FrameReader, *, name: str = "image", channel: int | None = None
) -> np.ndarray:
    """A whole grey image, read as every frame is (:class:`FrameReader`, the module's colour and bit-depth
    rule); for images that fit in memory (an image pair, a test frame), not for 500 Mpx frames.

    Raises
    ------
    FileNotFoundError
        ``source`` is a path to no file.
    ValueError
        The file cannot be decoded as an image (its name and the reason are given).
    """
    if isinstance(source, (str, os.PathLike)) and not Path(source).is_file():
        raise FileNotFoundError(f"{name}: no such file {source}")
    try:
        reader = open_frame(source, channel=channel)
    except (OSError, ValueError) as e:
        raise ValueError(f"{name}: cannot read image file {source} ({e})") from e
    try:
        return reader.read_full()
    finally:
        if not isinstance(source, FrameReader):
            reader.close()


# ------------------------------------------------------------------------------------------------- the writer
def write_tiled_tiff(
    path: str | os.PathLike,
    shape: tuple[int, int],
    tiles: Iterable[np.ndarray],
    *,
    dtype: np.dtype | type = np.uint8,
    tile: int = 512,
    compression: str | None = None,
    bigtiff: bool = True,
    description: str | None = None,
) -> Path:
    """Write a grey frame tile by tile to a tiled (Big)TIFF, never holding more than one tile row.

    Parameters
    ----------
    shape : (rows, cols)
        Frame size.
    tiles : iterable of ndarray
        Tiles in row-major order (all tiles of tile row 0, then tile row 1, ...); each ``(tile, tile)`` or
        smaller at the right and bottom edges.
    tile : int
        Tile side in pixels (a multiple of 16).
    compression : str or None
        tifffile compression name (``"zlib"``, ``"lzw"``, ``"zstd"``, ...) or None.
    """
    path = Path(path)
    rows, cols = (int(s) for s in shape)
    dtype = np.dtype(dtype)

    def padded() -> Iterator[np.ndarray]:
        for t in tiles:
            if t.shape != (tile, tile):
                full = np.zeros((tile, tile), dtype=dtype)
                full[: t.shape[0], : t.shape[1]] = t
                t = full
            yield np.ascontiguousarray(t, dtype=dtype)

    tmp = path.with_name(path.name + ".part")
    with tifffile.TiffWriter(tmp, bigtiff=bigtiff) as tw:
        tw.write(
            padded(),
            shape=(rows, cols),
            dtype=dtype,
            tile=(tile, tile),
            compression=compression,
            photometric="minisblack",
            description=description,
            metadata=None,
        )
    os.replace(tmp, path)
    return path


def striped_compressed(reader: FrameReader) -> bool:
    """Whether ``reader`` reads a TIFF of compressed full-width strips (a scanner's file), where every window
    decodes whole strips of the frame's width: the layout :func:`chunked_copy` transcodes."""
    if reader.mode != "segments" or reader._page.is_tiled:
        return False
    return int(reader._page.compression) != 1


def chunked_copy(path: str | os.PathLike, cache_dir: str | os.PathLike, *, tile: int = 512) -> Path:
    """``path`` itself, or, for a striped compressed TIFF (:func:`striped_compressed`), its tiled uncompressed
    BigTIFF copy in ``cache_dir`` (written once, band by band, each strip decoded once; reused while the
    source's size and modification time are the same: a run that resumes finds it).

    The copy holds the grey frame by the colour rule of this module (what every reader of the source gets
    without ``channel=``), so reading a window of it returns the same pixels as reading the source.
    """
    src = Path(path)
    with open_frame(src) as reader:
        if not striped_compressed(reader):
            return src
        st = src.stat()
        out = Path(cache_dir) / f"{src.stem}_{st.st_size:x}_{st.st_mtime_ns:x}_tiled.tif"
        if out.exists():
            return out
        out.parent.mkdir(parents=True, exist_ok=True)
        rows, cols = reader.shape

        def tiles() -> Iterator[np.ndarray]:
            for r0 in range(0, rows, tile):
                band = reader.read(r0, min(r0 + tile, rows), 0, cols)
                for c0 in range(0, cols, tile):
                    yield band[:, c0 : c0 + tile]

        write_tiled_tiff(out, (rows, cols), tiles(), dtype=reader.dtype, tile=tile,
                         description=f"tiled copy of {src.name}")
    logger.info("%s: striped and compressed; tiled copy written to %s", src, out)
    return out


class ThreadReaders:
    """One reader of a frame per thread: a TIFF read by tiles/strips seeks in its file, so threads do not
    share one (memory-mapped and in-memory frames are shared). ``frame`` is what ``shared`` was opened from
    (path, array or reader); :meth:`get` gives the calling thread's reader, :meth:`close` closes those
    opened."""

    def __init__(self, frame, shared: FrameReader, channel):
        path = frame.path if isinstance(frame, FrameReader) else None if isinstance(frame, np.ndarray) else frame
        self.path = path if shared.mode == "segments" else None
        self.shared, self.channel = shared, channel
        self.local = threading.local()
        self.opened: list[FrameReader] = []
        self.lock = threading.Lock()

    def get(self) -> FrameReader:
        if self.path is None:
            return self.shared
        r = getattr(self.local, "reader", None)
        if r is None:
            r = self.local.reader = open_frame(self.path, channel=self.channel)
            with self.lock:
                self.opened.append(r)
        return r

    def close(self) -> None:
        for r in self.opened:
            r.close()
