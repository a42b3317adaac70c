"""Shared helpers of the benchmarks: machine description and table printing."""

from __future__ import annotations

import os
import platform

import numba
import numpy as np


def machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "?")
    except OSError:
        model = platform.processor() or "?"
    return (
        f"{model}; {os.cpu_count()} logical CPUs; numba {numba.__version__} ({numba.get_num_threads()} threads); "
        f"numpy {np.__version__}; Python {platform.python_version()}"
    )


def table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """Markdown table: ``columns`` are (key, format spec) pairs."""
    head = "| " + " | ".join(k for k, _ in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(format(r[k], f) for k, f in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])
