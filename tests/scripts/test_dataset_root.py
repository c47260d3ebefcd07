"""A mistyped dataset folder: every lerobot-salt CLI that reads a dataset says so in one line, creates nothing.

Before the shared check (``lerobot_salt.data.reading.check_dataset_dir``), ``--dataset.root=<typo>``
made LeRobot create the folder empty and ask the Hub for ``repo_id`` (a long traceback ending in
``OfflineModeIsEnabled``).
"""

import sys

import pytest

from lerobot_salt.data.reading import check_dataset_dir, load_episodes


def _run(monkeypatch, module_name: str, func: str, args: list[str]):
    import importlib

    module = importlib.import_module(f"lerobot_salt.scripts.{module_name}")
    monkeypatch.setattr(sys, "argv", [module_name, *args])
    return getattr(module, func)()


def _error_lines(monkeypatch, capsys, module_name: str, args: list[str]) -> list[str]:
    """Run the console entry ``main`` (no LEROBOT_SALT_TRACEBACK): it exits 1; its stderr lines, no traceback."""
    monkeypatch.delenv("LEROBOT_SALT_TRACEBACK", raising=False)
    with pytest.raises(SystemExit) as exit_info:
        _run(monkeypatch, module_name, "main", args)
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert not any("Traceback" in line for line in err)
    return err


@pytest.mark.parametrize(
    ("module_name", "func", "args"),
    [
        ("train_tokenizer", "train_tokenizer", ["--dataset.repo_id=local/x", "--dataset.root={root}",
                                                 "--tokenizer.type=bin", "--output_dir={out}"]),
        ("probe", "probe", ["--mode=continuous", "--dataset.root={root}", "--output_dir={out}"]),
        ("report", "report", ["--dataset.root={root}", "--output_dir={out}"]),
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
    assert not out.exists()  # nor the output directory (train-tokenizer made it before reading the dataset)


def test_check_dataset_dir_accepts_folders_and_none_and_rejects_a_file(tmp_path):
    check_dataset_dir(None)  # LeRobot's cache / the Hub: left to LeRobot
    check_dataset_dir(tmp_path)
    (tmp_path / "info.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="info.json is not a directory"):
        check_dataset_dir(tmp_path / "info.json")
    with pytest.raises(FileNotFoundError, match="no such dataset directory"):
        load_episodes("local/x", root=tmp_path / "missing")
    assert not (tmp_path / "missing").exists()


@pytest.mark.parametrize("module_name", ["train_tokenizer", "probe", "report", "label_verbs", "build_lm"])
def test_console_entry_prints_one_line_and_exits_1(tmp_path, monkeypatch, capsys, module_name):
    """The console entry (``main``) turns a bad path into one ``error:`` line, no traceback, exit status 1."""
    root = tmp_path / "typo"
    flag = "--root" if module_name in ("label_verbs", "build_lm") else "--dataset.root"
    args = [f"{flag}={root}", f"--output_dir={tmp_path / 'out'}"][: 1 if module_name == "label_verbs" else 2]
    if module_name == "train_tokenizer":
        args += ["--dataset.repo_id=local/x", "--tokenizer.type=bin"]
    if module_name == "probe":
        args += ["--mode=continuous"]
    err = _error_lines(monkeypatch, capsys, module_name, args)
    assert err[-1].startswith(f"error: no such dataset directory: {root} ")
    monkeypatch.setenv("LEROBOT_SALT_TRACEBACK", "1")
    with pytest.raises(FileNotFoundError, match="no such dataset directory"):
        _run(monkeypatch, module_name, "main", args)


@pytest.mark.parametrize(
    ("module_name", "flag"),
    [
        ("probe", "--tokenizer={tok}"),
        ("report", "--tokenizers=[{tok}]"),
        ("report", "--tokenizers=[{tmp}/ok,{tok}]"),
    ],
)
@pytest.mark.parametrize(
    "typo", ["outputs/tok/vqvae/tokenizr", "./outputs/tok/vqvae/tokenizr", "{tmp}/tokenizr"]
)
def test_a_mistyped_tokenizer_path_is_one_no_such_directory_line(
    tmp_path, monkeypatch, capsys, module_name, flag, typo
):
    """Not a Hub repo-id validation error, no Hub call, before any data is read, nothing created."""
    from lerobot_salt.tokenizers import base

    def no_hub(*args, **kwargs):
        raise AssertionError("a path-like --tokenizer was sent to the Hub")

    monkeypatch.setattr(base, "snapshot_download", no_hub)
    (tmp_path / "outputs" / "tok" / "vqvae").mkdir(parents=True)
    (tmp_path / "ok").mkdir()  # an existing directory before the typo: the check goes on to the next one
    (tmp_path / "dataset").mkdir()  # exists, but holds nothing: the tokenizer is checked before reading it
    monkeypatch.chdir(tmp_path)
    tok = typo.format(tmp=tmp_path)
    out = tmp_path / "out"
    args = ["--dataset.root=dataset", flag.format(tok=tok, tmp=tmp_path), f"--output_dir={out}"]
    err = _error_lines(monkeypatch, capsys, module_name, args)
    assert err[-1].startswith(f"error: no such directory: {tok} ({(tmp_path / tok).resolve()})")
    assert not any("HFValidationError" in line or "Repo id" in line for line in err)
    assert not out.exists() and not (tmp_path / "outputs" / "tok" / "vqvae" / "tokenizr").exists()


def test_a_tokenizer_file_is_one_line_too(tmp_path, monkeypatch, capsys):
    (tmp_path / "model.safetensors").write_bytes(b"")
    args = [
        "--dataset.root=.",
        f"--tokenizer={tmp_path / 'model.safetensors'}",
        f"--output_dir={tmp_path / 'o'}",
    ]
    monkeypatch.chdir(tmp_path)
    err = _error_lines(monkeypatch, capsys, "probe", args)
    assert err[-1] == (
        f"error: {tmp_path / 'model.safetensors'} is a file; pass the directory save_pretrained wrote "
        "(tokenizer_config.json inside)"
    )


@pytest.mark.parametrize("case", ["empty_root", "no_root"])
def test_a_dataset_neither_on_disk_nor_on_the_hub_is_one_line(tmp_path, case):
    """An empty --dataset.root, or no root and a repo id LeRobot's cache lacks: the Hub is asked (offline in
    the tests), and its failure is one FileNotFoundError line, not LeRobot's OfflineModeIsEnabled traceback."""
    from lerobot.utils.constants import HF_LEROBOT_HOME

    repo_id = "local/surely_not_cached_x"
    root = tmp_path / "empty" if case == "empty_root" else None
    if root is not None:
        root.mkdir()
    with pytest.raises(FileNotFoundError) as err:
        load_episodes(repo_id, root=root)
    message = str(err.value)
    assert "\n" not in message and "could not be fetched (OfflineModeIsEnabled: " in message
    if root is not None:
        assert message.startswith(f"{root} is empty (no meta/info.json), and the Hub dataset '{repo_id}'")
        assert list(root.iterdir()) == []  # nothing written into it
    else:
        assert message.startswith(f"'{repo_id}' is not in LeRobot's cache ({HF_LEROBOT_HOME / repo_id})")
        assert not (HF_LEROBOT_HOME / repo_id).exists()
