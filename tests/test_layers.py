"""DESIGN.md's layers: each package imports only the ones below it, and synthetic data stay out of the layers
(only the demo, pipeline.demo with its mechanical experiment pipeline.mechanical, and the CLI's pair demo
render synthetic data)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: layer of each package (dic/kernels is layer 1 inside dic)
LAYERS = {"dic.kernels": 1, "dic": 2, "tracking": 3, "metrics": 4, "pipeline": 5}
#: the modules of the layers allowed to import synthetic/
SYNTHETIC_USERS = {"pipeline.demo", "pipeline.mechanical", "pipeline.cli"}


def _layer(module: str) -> int | None:
    for pkg in sorted(LAYERS, key=len, reverse=True):
        if module == pkg or module.startswith(pkg + "."):
            return LAYERS[pkg]
    return None


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [(node.lineno, node.module)] + [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


MODULES = sorted(p for pkg in ("dic", "tracking", "metrics", "pipeline") for p in (ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_imports_a_layer_above_it(path):
    module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
    own = _layer(module)
    for line, name in _imports(path):
        other = _layer(name)
        if other is not None:
            assert other <= own, f"{path.relative_to(ROOT)}:{line}: layer {own} imports {name} (layer {other})"
        if name == "synthetic" or name.startswith("synthetic."):
            assert module in SYNTHETIC_USERS, f"{path.relative_to(ROOT)}:{line}: a layer imports {name}"


def test_the_check_sees_imports(tmp_path):
    assert any(n == "dic.status" for _, n in _imports(ROOT / "dic" / "correlate.py"))
    assert _layer("dic.kernels.icgn") == 1 and _layer("dic.status") == 2 and _layer("numpy") is None
    # the upward import the kernels had (dic/kernels/icgn.py importing dic.status) is what it catches
    bad = tmp_path / "k.py"
    bad.write_text("from dic.status import Status\n")
    assert [(_layer(n), n) for _, n in _imports(bad)] == [(2, "dic.status"), (2, "dic.status.Status")]
