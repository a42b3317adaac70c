"""The README's generated sections, from their sources: ``python -m pipeline.readme README.md`` rewrites them.

Each section sits between ``<!-- generated: NAME ... -->`` and ``<!-- /generated: NAME -->`` and is made by
one function: ``hdf5-layout`` by :func:`pipeline.store.readme_table` (the output file's layout table),
``dic-settings`` by :func:`pipeline.config.settings_table` (``dic.Settings`` from its docstring). A test
checks that the README holds exactly what they make.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

from pipeline.config import settings_table
from pipeline.store import readme_table

__all__ = ["SECTIONS", "begin", "end", "section", "update"]

#: name -> the function that writes the section
SECTIONS: dict[str, Callable[[], str]] = {"hdf5-layout": readme_table, "dic-settings": settings_table}


def begin(name: str) -> str:
    return f"<!-- generated: {name} (python -m pipeline.readme README.md; edit its source, not this table) -->"


def end(name: str) -> str:
    return f"<!-- /generated: {name} -->"


def section(text: str, name: str) -> str:
    """The generated section ``name`` of a README's ``text`` (without its markers)."""
    if begin(name) not in text or end(name) not in text:
        raise ValueError(f"no generated section {name!r} ({begin(name)!r} ... {end(name)!r})")
    return text.split(begin(name), 1)[1].split(end(name), 1)[0].strip("\n")


def update(path: Path) -> bool:
    """Rewrite every generated section of the README at ``path``; returns whether it changed."""
    text = old = Path(path).read_text()
    for name, make in SECTIONS.items():
        section(text, name)  # both markers present
        head, rest = text.split(begin(name), 1)
        _, tail = rest.split(end(name), 1)
        text = f"{head}{begin(name)}\n{make()}\n{end(name)}{tail}"
    if text != old:
        Path(path).write_text(text)
    return text != old


if __name__ == "__main__":  # pragma: no cover - python -m pipeline.readme README.md
    if len(sys.argv) != 2:
        sys.exit("usage: python -m pipeline.readme README.md")
    print("rewrote" if update(Path(sys.argv[1])) else "unchanged", sys.argv[1])
