"""The two users of atomic_directory: ActionTokenizer.save_pretrained and build_instruction_lm never delete a
file they did not write, replace their own previous artifact, and work in the current directory."""

import json
import os
import stat

import pytest
import torch

from lerobot_salt.lm.builder import BUILD_INFO_NAME, LMPretrainConfig, build_instruction_lm
from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.bin import BinConfig, BinTokenizer

TOKENIZER_FILES = ["README.md", "model.safetensors", "tokenizer_config.json"]


def bin_tokenizer(n_bins: int) -> BinTokenizer:
    chunks = torch.rand(16, 8, 7) * 2 - 1
    chunks[..., 6] = chunks[..., 6].sign()  # the gripper is binary after normalization
    return BinTokenizer(BinConfig(n_bins=n_bins)).fit(chunks)


def test_save_pretrained_into_a_dataset_folder_keeps_the_dataset(tmp_path):
    root = tmp_path / "dataset"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text('{"codebase_version": "v3.0"}')
    (root / "data.parquet").write_bytes(b"PAR1")
    bin_tokenizer(16).save_pretrained(root)
    assert sorted(p.name for p in root.iterdir()) == sorted(["data.parquet", "meta", *TOKENIZER_FILES])
    assert (root / "meta" / "info.json").read_text() == '{"codebase_version": "v3.0"}'
    assert ActionTokenizer.from_pretrained(root).config.n_bins == 16


def test_save_pretrained_dot_works_and_keeps_the_users_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    assert bin_tokenizer(16).save_pretrained(".") == type(tmp_path)(".")
    bin_tokenizer(32).save_pretrained(".")  # a previous tokenizer: replaced
    assert os.getcwd() == str(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["notes.txt", *TOKENIZER_FILES])
    assert ActionTokenizer.from_pretrained(".").config.n_bins == 32
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_save_pretrained_refuses_to_overwrite_a_foreign_readme_or_config(tmp_path):
    project = tmp_path / "project"
    project.mkdir()
    (project / "README.md").write_text("# my project")
    with pytest.raises(FileExistsError, match=r"\['README.md'\].*not from a saved lerobot-salt action tok"):
        bin_tokenizer(16).save_pretrained(project)
    assert sorted(p.name for p in project.iterdir()) == ["README.md"]
    hf_text_tokenizer = tmp_path / "qwen"  # a transformers tokenizer also has a tokenizer_config.json
    hf_text_tokenizer.mkdir()
    (hf_text_tokenizer / "tokenizer_config.json").write_text(json.dumps({"model_max_length": 512}))
    with pytest.raises(FileExistsError, match="tokenizer_config.json"):
        bin_tokenizer(16).save_pretrained(hf_text_tokenizer)
    assert json.loads((hf_text_tokenizer / "tokenizer_config.json").read_text()) == {"model_max_length": 512}


def test_tokenizer_artifact_modes_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = bin_tokenizer(16).save_pretrained(tmp_path / "bin")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o755
    assert {stat.S_IMODE((path / n).stat().st_mode) for n in TOKENIZER_FILES} == {0o644}


def test_build_instruction_lm_rebuilds_its_own_directory_and_keeps_foreign_files(tmp_path):
    cfg = LMPretrainConfig(
        hidden_size=16, num_hidden_layers=1, num_attention_heads=2, num_key_value_heads=1, intermediate_size=32,
        vocab_size=300, steps=2, batch_size=4, warmup_steps=1,
    )  # fmt: skip
    texts = ["put the cup in the sink", "open the drawer"] * 4
    out = build_instruction_lm(texts, tmp_path / "lm", cfg)
    (out / "oracle_check.json").write_text("{}")  # what lerobot-salt-build-lm adds; stale after a rebuild
    (out / "my_notes.md").write_text("keep")
    build_instruction_lm(texts, out, cfg)
    names = sorted(p.name for p in out.iterdir())
    assert "oracle_check.json" not in names and "my_notes.md" in names and BUILD_INFO_NAME in names
    assert {"config.json", "model.safetensors", "tokenizer.json"} <= set(names)
    hf_model = tmp_path / "hf_model"  # a transformers model that we did not build: never overwritten
    hf_model.mkdir()
    (hf_model / "config.json").write_text("{}")
    with pytest.raises(FileExistsError, match=r"\['config.json'\].*built instruction LM"):
        build_instruction_lm(texts, hf_model, cfg)
    assert sorted(p.name for p in hf_model.iterdir()) == ["config.json"]
