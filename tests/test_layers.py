"""docs/architecture.md's layers: a module of ``lerobot_salt/`` imports only its own layer and the ones below.

The exceptions are the three the document lists (each an import inside a function).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "lerobot_salt"
# Top to bottom, as drawn; analysis and envs share a layer (neither imports the other).
LAYERS = [{"scripts"}, {"analysis", "envs"}, {"policies"}, {"tokenizers"}, {"lm"}, {"data"},
          {"atomic", "optim", "threads", "extras"}]  # fmt: skip
EXCEPTIONS = {
    ("data/synthetic.py", "lerobot_salt.envs.synthetic.world"),
    ("data/synthetic.py", "lerobot_salt.envs.synthetic.dart"),
    ("data/synthetic.py", "lerobot_salt.analysis"),  # the moved dataset summary, re-exported for one release
    ("tokenizers/fast/interop.py", "lerobot_salt.scripts"),
    ("tokenizers/vqvae/minivla.py", "lerobot_salt.scripts"),
    ("envs/synthetic/report.py", "lerobot_salt.scripts"),
}


def _depth(module: str) -> int | None:
    parts = module.split(".")
    if len(parts) < 2:
        return None
    return next((i for i, layer in enumerate(LAYERS) if parts[1] in layer), None)


def _imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("lerobot_salt"):
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("lerobot_salt")]
    return found


def test_no_module_imports_a_higher_layer() -> None:
    upward, checked = [], 0
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        own = _depth("lerobot_salt." + rel.removesuffix(".py").replace("/", "."))
        if own is None:  # lerobot_salt/__init__.py registers everything
            continue
        for line, module in _imports(path):
            target = _depth(module)
            checked += 1
            if target is not None and target < own and (rel, module) not in EXCEPTIONS:
                upward.append(f"{rel}:{line} imports {module}")
    assert checked > 300
    assert not upward, "imports from a higher layer (docs/architecture.md):\n" + "\n".join(upward)


def test_every_subpackage_has_a_layer() -> None:
    names = {
        p.name.removesuffix(".py")
        for p in PACKAGE.iterdir()
        if p.suffix == ".py" or (p / "__init__.py").is_file()
    }
    assert names - {"__init__"} == set().union(*LAYERS)
