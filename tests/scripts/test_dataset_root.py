"""A mistyped dataset folder: every lerobot-salt CLI that reads a dataset says so in one line, creates nothing.

Before the shared check (``lerobot_salt.tokenizers.chunking.check_dataset_dir``), ``--dataset.root=<typo>``
made LeRobot create the folder empty and ask the Hub for ``repo_id`` (a long traceback ending in
``OfflineModeIsEnabled``).
"""

import sys

import pytest

from lerobot_salt.tokenizers.chunking import check_dataset_dir, load_episodes


def _run(monkeypatch, module_name: str, func: str, args: list[str]):
    import importlib

    module = importlib.import_module(f"lerobot_salt.scripts.{module_name}")
    monkeypatch.setattr(sys, "argv", [module_name, *args])
    return getattr(module, func)()


@pytest.mark.parametrize(
    ("module_name", "func", "args"),
    [
        ("train_tokenizer", "train_tokenizer", ["--dataset.repo_id=local/x", "--dataset.root={root}",
                                                 "--tokenizer.type=bin", "--output_dir={out}"]),
        ("probe", "probe", ["--mode=continuous", "--dataset.root={root}", "--output_dir={out}"]),
        ("label_verbs", "label_verbs", ["--root={root}"]),
        ("build_lm", "build_lm", ["--root={root}", "--output_dir={out}"]),
    ],
)  # fmt: skip
def test_cli_with_missing_dataset_dir_names_it_and_creates_nothing(
    tmp_path, monkeypatch, module_name, func, args
):
    root, out = tmp_path / "typo" / "datset", tmp_path / "out"
    args = [a.format(root=root, out=out) for a in args]
    with pytest.raises(FileNotFoundError) as err:
        _run(monkeypatch, module_name, func, args)
    message = str(err.value)
    assert message.startswith(f"no such dataset directory: {root} ")
    assert "\n" not in message
    assert not (tmp_path / "typo").exists()  # neither the dataset folder nor its parent was created


def test_check_dataset_dir_accepts_folders_and_none_and_rejects_a_file(tmp_path):
    check_dataset_dir(None)  # LeRobot's cache / the Hub: left to LeRobot
    check_dataset_dir(tmp_path)
    (tmp_path / "info.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="info.json is not a directory"):
        check_dataset_dir(tmp_path / "info.json")
    with pytest.raises(FileNotFoundError, match="no such dataset directory"):
        load_episodes("local/x", root=tmp_path / "missing")
    assert not (tmp_path / "missing").exists()
