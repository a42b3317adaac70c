"""Segmentation of the reference frame of the 500 Mpx benchmark, with 1 and 2 threads (issue 11).

    python bench/bench_segment.py                   # frame 0 of bench_pipeline_500mpx (94.5 px/mm, 500 Mpx)
    python bench/bench_segment.py --px-per-mm 20    # ~22 Mpx, seconds
    python bench/bench_segment.py --threads 1 2 4   # the thread counts measured
    python bench/bench_segment.py --threads 2 --save /tmp/main.npz        # keep the table (on main)
    python bench/bench_segment.py --threads 2 --against /tmp/main.npz     # per-particle differences to it

The frame is the first of ``bench/bench_pipeline_500mpx.py``'s sequence (the letter's box, 73 particles of 20
and 30 mm, uint8 tiled BigTIFF), rendered once and cached under ``bench/cache/`` (shared with that benchmark and
``bench_tracking_memory.py``). For each thread count a fresh child process runs
``tracking.segment(path, threads=N)`` (the coarse pass at 1/13, then every particle refined at full resolution
in its own window, read by tiles through its thread's reader): wall time, CPU time (user + system: on a busy
machine the wall time says little, the CPU time does), peak resident memory (``getrusage``: the child alone)
and the number of particles. The tables of every thread count are checked to be the same, bit for bit
(centroids, areas, masks, contours, grey statistics, kinds). The floor of issue 11 is 20 s on 2 cores.

``--save`` writes the first thread count's table (centroids, areas, radii, contours, masks) to an ``.npz``;
``--against`` compares the table with such a file, particle by particle (matched by nearest centroid): the
centroid shift, the radius and area differences, the pixels whose mask membership differs, and the distance
from each contour vertex to the other contour (polyline), as max over particles and their median.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from bench.bench_tracking_memory import CACHE, _paths, _render  # noqa: E402


def _digest(tab) -> str:
    """One hash of everything a particle table holds."""
    h = hashlib.sha256()
    for p in tab:
        for a in (p.centroid, p.contour, p.mask_bits):
            h.update(a.tobytes())
        h.update(repr((p.id, p.kind, p.area, p.bbox, p.grey_mean, p.grey_std, p.on_border)).encode())
    return h.hexdigest()[:16]


def _save(tab, path: str) -> None:
    arrays = {"centroids": tab.centroids, "areas": tab.areas, "radii": tab.radii, "bboxes": tab.bboxes,
              "kinds": np.array(tab.kinds)}
    for p in tab:
        arrays[f"contour_{p.id}"] = p.contour
        arrays[f"mask_{p.id}"] = p.mask_bits
        arrays[f"shape_{p.id}"] = np.array(p.mask_shape)
    np.savez_compressed(path, **arrays)


def _to_polyline(points: np.ndarray, contour: np.ndarray) -> np.ndarray:
    """Distance from each of ``points`` (K, 2) to the closed polyline ``contour`` (M, 2)."""
    from scipy.spatial import cKDTree

    c = np.vstack([contour, contour[:1]])
    _, j = cKDTree(contour).query(points)
    best = np.full(len(points), np.inf)
    for s in (j - 1, j):  # the segments on either side of the nearest vertex
        s = s % len(contour)
        a, b = c[s], c[s + 1]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", points - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-30), 0, 1)
        best = np.minimum(best, np.hypot(*(a + t[:, None] * ab - points).T))
    return best


def _compare(tab, path: str) -> list[dict]:
    """Per-particle differences of ``tab`` to the table saved at ``path`` (see the module docstring)."""
    ref = np.load(path)
    rc = ref["centroids"]
    rows = []
    for p in tab:
        k = int(np.argmin(np.hypot(*(rc - p.centroid).T)))
        x0, y0, x1, y1 = p.bbox
        a0, b0, a1, b1 = ref["bboxes"][k]
        h, w = ref[f"shape_{k}"]
        rm = np.unpackbits(ref[f"mask_{k}"], count=h * w).reshape(h, w).astype(bool)
        X0, Y0, X1, Y1 = min(x0, a0), min(y0, b0), max(x1, a1), max(y1, b1)
        m1 = np.zeros((Y1 - Y0, X1 - X0), bool)
        m2 = m1.copy()
        m1[y0 - Y0:y1 - Y0, x0 - X0:x1 - X0] = p.mask
        m2[b0 - Y0:b1 - Y0, a0 - X0:a1 - X0] = rm
        rcont = ref[f"contour_{k}"]
        d = np.concatenate([_to_polyline(p.contour, rcont), _to_polyline(rcont, p.contour)])
        rows.append({"centroid": float(np.hypot(*(p.centroid - rc[k]))), "radius": p.radius - ref["radii"][k],
                     "area": p.area - ref["areas"][k], "pixels": int(np.count_nonzero(m1 != m2)),
                     "contour_max": float(d.max()), "contour_mean": float(d.mean()),
                     "kind": p.kind == str(ref["kinds"][k])})
    return rows


def _child(path: str, threads: int, out: str, save: str | None = None, against: str | None = None) -> None:
    import numba

    from tracking import segment

    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    t, c = time.perf_counter(), time.process_time()
    tab = segment(path, threads=threads)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    if save:
        _save(tab, save)
    diffs = _compare(tab, against) if against else None
    Path(out).write_text(json.dumps({"wall": wall, "cpu": cpu, "rss": rss, "n": len(tab),
                                     "rigid": sum(k == "rigid" for k in tab.kinds), "digest": _digest(tab),
                                     "diffs": diffs}))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=94.5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save", default=None, help="write the first thread count's table to this .npz")
    ap.add_argument("--against", default=None, help="compare every table with this .npz (from --save)")
    args = ap.parse_args(argv)
    args.frames, args.step, args.compression = 1, 2, None  # the names bench_tracking_memory's helpers read
    CACHE.mkdir(parents=True, exist_ok=True)
    path = _paths(args)[0]
    ctx = mp.get_context("spawn")
    if not path.exists():
        child = ctx.Process(target=_render, args=(args, CACHE / "render_times.json"))
        child.start()
        child.join()
        if child.exitcode != 0:
            raise SystemExit(f"rendering failed (exit code {child.exitcode})")
    print(f"machine: {machine()}; load average %.1f %.1f %.1f before the run" % os.getloadavg())
    rows = []
    for i, n in enumerate(args.threads):
        out = CACHE / f"segment_{n}.json"
        child = ctx.Process(target=_child, args=(str(path), n, str(out), args.save if i == 0 else None,
                                                 args.against))
        child.start()
        child.join()
        if child.exitcode != 0:
            raise SystemExit(f"segmentation with {n} threads failed (exit code {child.exitcode})")
        r = json.loads(out.read_text())
        rows.append({"threads": str(n), **r, "particles": f"{r['n']} ({r['rigid']} rigid)"})
    base = rows[0]["wall"]
    for r in rows:
        r["speed-up"] = base / r["wall"]
    import tifffile

    with tifffile.TiffFile(path) as f:
        shape = f.pages[0].shape
    print(f"frame {path.name}: {shape[1]} x {shape[0]} px = {shape[0] * shape[1] / 1e6:.0f} Mpx uint8, tiled")
    print(table(rows, [("threads", ""), ("wall", ".1f"), ("cpu", ".1f"), ("speed-up", ".2f"), ("rss", ".2f"),
                       ("particles", ""), ("digest", "")])
          .replace("| wall |", "| wall (s) |").replace("| cpu |", "| CPU (s) |").replace("| rss |", "| peak RSS (GB) |")
          .replace("| speed-up |", f"| wall speed-up over {rows[0]['threads']} |"))
    if args.against:
        for r in rows:
            d = r["diffs"]
            col = {k: np.array([q[k] for q in d], dtype=np.float64) for k in d[0]}
            print(f"against {args.against}, {r['threads']} thread(s), {len(d)} particles: "
                  f"centroid max {col['centroid'].max():.4f} px (median {np.median(col['centroid']):.4f}); "
                  f"radius max |d| {np.abs(col['radius']).max():.4f} px (mean {col['radius'].mean():+.4f}); "
                  f"area max |d| {np.abs(col['area']).max():.0f} px (mean {col['area'].mean():+.1f}); "
                  f"mask pixels differing max {col['pixels'].max():.0f} (median {np.median(col['pixels']):.0f}); "
                  f"contour distance max {col['contour_max'].max():.4f} px (median of maxima "
                  f"{np.median(col['contour_max']):.4f}, mean {col['contour_mean'].mean():.5f}); "
                  f"kinds equal {int(col['kind'].sum())}/{len(d)}")
    same = len({r["digest"] for r in rows}) == 1
    print(f"the same table with every thread count: {'yes' if same else 'NO'}; floor: 20 s on 2 cores (issue 11)")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
