"""Issue 13's rule: knowledge of a tokenizer family lives with the family (docs/architecture.md).

Outside a family's own module or package (``tokenizers/bin.py``, ``fast/``, ``vqvae/``, ``salt.py``, the
moved-module shims and the package ``__init__`` that registers them) no module of ``lerobot_salt/`` or
``benchmarks/`` imports a family's tokenizer class, objective or converter (choosing a family by its *config*,
as ``--tokenizer.type`` does, is allowed), and none compares a value to a family's type name.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

import pytest

from lerobot_salt.tokenizers import ActionTokenizer, TokenizerConfig, TrainingObjective

ROOT = Path(__file__).resolve().parents[2]
# A family's own code, and the places that may name every family (the registry's imports, the shims).
FAMILY_FILES = {
    "lerobot_salt/tokenizers/bin.py",
    "lerobot_salt/tokenizers/salt.py",
    "lerobot_salt/tokenizers/__init__.py",
    "lerobot_salt/tokenizers/alignment.py",  # shim -> salt.py
    "lerobot_salt/tokenizers/fast_interop.py",  # shim -> fast/interop.py
    "lerobot_salt/tokenizers/minivla_interop.py",  # shim -> vqvae/minivla.py
}
FAMILY_PACKAGES = ("lerobot_salt/tokenizers/fast/", "lerobot_salt/tokenizers/vqvae/")
FAMILY_MODULES = (
    "lerobot_salt.tokenizers.bin",
    "lerobot_salt.tokenizers.fast",
    "lerobot_salt.tokenizers.vqvae",
    "lerobot_salt.tokenizers.salt",
    "lerobot_salt.tokenizers.alignment",
    "lerobot_salt.tokenizers.fast_interop",
    "lerobot_salt.tokenizers.minivla_interop",
)
# An expression that holds a tokenizer or its family (``tok.config.type``, ``row["tokenizer"]``); "fast" and "salt"
# are also the names of a dataset writer, a probe preset and benchmark stages, which are not families.
TOKENIZER_VALUE = re.compile(r"tokeniz|\btok\b|\.type\b|\[.type.\]|family")
# SALT's own throughput benchmark measures SALT's objective itself (as a family's tests do).
FAMILY_BENCHMARKS = {"benchmarks/bench_salt.py": "lerobot_salt.tokenizers.salt"}


def _consumer_files() -> list[Path]:
    files = [*sorted((ROOT / "lerobot_salt").rglob("*.py")), *sorted((ROOT / "benchmarks").rglob("*.py"))]
    return [
        p
        for p in files
        if (rel := p.relative_to(ROOT).as_posix()) not in FAMILY_FILES and not rel.startswith(FAMILY_PACKAGES)
    ]


def _family_configs() -> set[str]:
    """Names a consumer may import: each registered family's config class and the config types of its fields."""
    names = set()
    for cls in TokenizerConfig.get_known_choices().values():
        names.add(cls.__name__)
        names.update(
            f.type.__name__ if isinstance(f.type, type) else str(f.type)
            for f in cls.__dataclass_fields__.values()
        )
    return names


def _forbidden_names() -> set[str]:
    """Every tokenizer class and objective the family modules define (the base contract's own excluded)."""
    names = set()
    for module_name in (
        *FAMILY_MODULES,
        "lerobot_salt.tokenizers.fast.interop",
        "lerobot_salt.tokenizers.vqvae.minivla",
    ):
        module = importlib.import_module(module_name)
        for name, obj in vars(module).items():
            if (
                inspect.isclass(obj)
                and issubclass(obj, (ActionTokenizer, TrainingObjective))
                and obj not in (ActionTokenizer, TrainingObjective)
            ):
                names.add(name)
    return names


def test_the_rule_sees_the_families() -> None:
    """The scan is not vacuous: the families' classes and type names are the ones it looks for."""
    forbidden = _forbidden_names()
    assert {
        "BinTokenizer",
        "FastTokenizer",
        "LeRobotFastTokenizer",
        "VQVAETokenizer",
        "SaltObjective",
    } <= forbidden
    assert {"ReconstructionObjective"} <= forbidden
    assert {"BinConfig", "FastConfig", "VQVAEConfig", "SaltConfig", "AlignConfig"} <= _family_configs()
    assert set(TokenizerConfig.get_known_choices()) == {"bin", "fast", "fast_lerobot", "vqvae", "salt"}
    assert len(_consumer_files()) > 50


@pytest.mark.parametrize("path", _consumer_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_consumer_names_a_family(path: Path) -> None:
    rel = path.relative_to(ROOT).as_posix()
    forbidden, configs = _forbidden_names(), _family_configs()
    type_names = set(TokenizerConfig.get_known_choices())
    problems = []
    for node in ast.walk(ast.parse(path.read_text(), filename=rel)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("lerobot_salt.tokenizers"):
            if FAMILY_BENCHMARKS.get(rel) == node.module:
                continue
            family_module = node.module.startswith(FAMILY_MODULES)
            for alias in node.names:
                if alias.name in forbidden or (family_module and alias.name not in configs):
                    problems.append(f"line {node.lineno}: imports {alias.name} from {node.module}")
        elif isinstance(node, ast.Import):
            problems += [
                f"line {node.lineno}: imports {a.name}"
                for a in node.names
                if a.name.startswith(FAMILY_MODULES)
            ]
        elif isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            about_tokenizer = any(TOKENIZER_VALUE.search(ast.unparse(side)) for side in sides)
            for side in sides:
                values = side.elts if isinstance(side, (ast.Tuple, ast.List, ast.Set)) else [side]
                hits = [v.value for v in values if isinstance(v, ast.Constant) and v.value in type_names]
                if hits and about_tokenizer:
                    problems.append(
                        f"line {node.lineno}: tests a tokenizer against the family name(s) {hits}"
                    )
    assert not problems, f"{rel} names a tokenizer family outside the family modules: " + "; ".join(problems)


@pytest.mark.parametrize(
    ("old", "new", "names"),
    [
        (
            "alignment",
            "salt",
            ["SaltConfig", "AlignConfig", "SaltObjective", "salt_objective", "prefix_slots"],
        ),
        ("fast_interop", "fast.interop", ["LeRobotFastConfig", "import_lerobot_fast", "main", "_read_json"]),
        ("minivla_interop", "vqvae.minivla", ["minivla_to_vqvae", "import_minivla_vq", "main", "_flatten"]),
    ],
)
def test_moved_modules_keep_their_old_import_path(old: str, new: str, names: list[str]) -> None:
    """For one release the old module path gives the very objects of the new one (private names included)."""
    old_module = importlib.import_module(f"lerobot_salt.tokenizers.{old}")
    new_module = importlib.import_module(f"lerobot_salt.tokenizers.{new}")
    for name in names:
        assert getattr(old_module, name) is getattr(new_module, name), name
    assert getattr(new_module, names[0]).__module__ == new_module.__name__
    with pytest.raises(AttributeError):
        old_module.no_such_name  # noqa: B018
