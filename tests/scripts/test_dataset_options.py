"""``--dataset.*`` of lerobot-salt-train-tokenizer: the dataset reader's options reused, flags and defaults unchanged.

``TokenizerDatasetConfig`` extends ``data.reading.ActionDatasetConfig`` (repo_id, root, action_key) with the
episode selection and split; the values below are the ones the CLI had before it reused them.
"""

from __future__ import annotations

import dataclasses
import re
import sys

import draccus
import pytest

from lerobot_salt.data.reading import ActionDatasetConfig
from lerobot_salt.scripts import train_tokenizer
from lerobot_salt.tokenizers.training import TokenizerDatasetConfig, TrainTokenizerConfig

# (flag, type shown by --help, default shown by --help), in --help's order.
HELP_OPTIONS = [
    ("--dataset.repo_id", "str", "None"),
    ("--dataset.root", "[str]", "None"),
    ("--dataset.action_key", "str", "action"),
    ("--dataset.episodes", "[list[int]]", "None"),
    ("--dataset.val_fraction", "float", "0.1"),
    ("--dataset.split_seed", "int", "42"),
]


def test_fields_defaults_and_order_are_the_clis() -> None:
    assert issubclass(TokenizerDatasetConfig, ActionDatasetConfig)
    fields = [(f.name, f.default) for f in dataclasses.fields(TokenizerDatasetConfig)]
    assert fields == [
        ("repo_id", dataclasses.MISSING),  # still required (not ActionDatasetConfig's "local/dataset")
        ("root", None),
        ("action_key", "action"),
        ("episodes", None),
        ("val_fraction", 0.1),
        ("split_seed", 42),
    ]
    with pytest.raises(TypeError, match="repo_id"):
        TokenizerDatasetConfig()
    assert TokenizerDatasetConfig("x", "/data") == TokenizerDatasetConfig(repo_id="x", root="/data")


def test_parsed_defaults_are_unchanged() -> None:
    cfg = draccus.parse(TrainTokenizerConfig, args=["--dataset.repo_id=local/x", "--output_dir=unused"])
    assert dataclasses.asdict(cfg.dataset) == {
        "repo_id": "local/x", "root": None, "action_key": "action", "episodes": None, "val_fraction": 0.1,
        "split_seed": 42,
    }  # fmt: skip
    with pytest.raises(draccus.utils.DecodingError, match="Missing required field"):
        draccus.parse(TrainTokenizerConfig, args=["--output_dir=unused"])


def test_help_lists_the_same_dataset_flags(monkeypatch, capsys) -> None:
    monkeypatch.setenv("COLUMNS", "400")  # one line per option
    monkeypatch.setattr(sys, "argv", ["lerobot-salt-train-tokenizer", "--help"])
    with pytest.raises(SystemExit):
        train_tokenizer.main()
    out = capsys.readouterr().out
    section = out[out.index("TokenizerDatasetConfig ['dataset']:") :]
    found = re.findall(r"^\s+(--dataset\.\w+) (\S+)\s.*?\(default: ([^)]*)\)$", section, flags=re.M)
    assert found == HELP_OPTIONS
