"""Every console script of pyproject.toml answers ``--help`` (in process: argparse formats every field's help).

A field comment with a bare ``%`` (e.g. "episode id k % n") made argparse's help formatting raise
``TypeError: must be real number, not dict`` for ``lerobot-salt-simpler-report --help``.
"""

from __future__ import annotations

import importlib
import sys
import tomllib
from pathlib import Path

import pytest

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"
SCRIPTS = tomllib.loads(PYPROJECT.read_text())["project"]["scripts"]


def _load(target: str):
    module, _, func = target.partition(":")
    try:
        return getattr(importlib.import_module(module), func)
    except ModuleNotFoundError as err:  # an extra's dependency, not installed in this venv
        if err.name and err.name.startswith("lerobot_salt"):
            raise
        pytest.skip(f"{module} needs {err.name}")


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_console_script_help(
    name: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    main = _load(SCRIPTS[name])
    monkeypatch.setattr(sys, "argv", [name, "--help"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code in (0, None), f"{name} --help exited with {exit_info.value.code}"
    out = capsys.readouterr().out
    assert "usage" in out.lower() and "--" in out, f"{name} --help printed no usage:\n{out[:500]}"
