"""Tokenizer Hub round trips through the real ``huggingface_hub`` code, with only the HTTP layer faked.

``fake_hub`` (``tests/fixtures/hub.py``) is an in-memory Hub behind ``httpx.MockTransport``. Nothing of
lerobot-salt is mocked: ``push_to_hub`` / ``from_pretrained`` run unchanged, and so do huggingface_hub's
cache, revision and offline logic.
"""

from __future__ import annotations

import json

import pytest
import torch
from huggingface_hub import ModelCard

from lerobot_salt.tokenizers import ActionTokenizer
from tests.fixtures.hub import ENDPOINT
from tests.tokenizers._data import fitted_tokenizer, normalized_chunks


@pytest.mark.parametrize("name", ["bin", "fast", "vqvae"])
def test_push_then_load_by_repo_id_gives_the_same_tokenizer(name, fake_hub):
    tok = fitted_tokenizer(name)
    url = tok.push_to_hub(f"someone/{name}-tok", private=True, token="hf_test")
    commit = fake_hub.commits[-1]
    assert (
        url == f"{ENDPOINT}/someone/{name}-tok/commit/{fake_hub.repos[f'someone/{name}-tok']['main']['sha']}"
    )
    assert commit["summary"] == f"Upload {name} tokenizer" and commit["ref"] == "main"
    assert commit["files"] == ["README.md", "model.safetensors", "tokenizer_config.json"]
    assert fake_hub.private[f"someone/{name}-tok"] is True and "hf_test" in fake_hub.tokens
    loaded = ActionTokenizer.from_pretrained(f"someone/{name}-tok")
    assert type(loaded) is type(tok)
    x = normalized_chunks(tok, 1)[:16]
    assert torch.equal(loaded.encode(x).ids, tok.encode(x).ids)
    for key, value in tok.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def test_branch_pr_and_revision_reach_the_hub(fake_hub, tmp_path):
    tok = fitted_tokenizer("bin")
    tok.push_to_hub("someone/tok")
    other = fitted_tokenizer("bin", n_bins=16)
    other.push_to_hub("someone/tok", revision="v2", commit_message="16 bins", commit_description="coarser")
    commit = fake_hub.commits[-1]
    assert (commit["ref"], commit["summary"], commit["description"]) == ("v2", "16 bins", "coarser")
    # main is untouched; revision selects the branch.
    assert ActionTokenizer.from_pretrained("someone/tok").vocab_size == tok.vocab_size
    assert ActionTokenizer.from_pretrained("someone/tok", revision="v2").vocab_size == other.vocab_size
    pr = other.push_to_hub("someone/tok", create_pr=True)
    assert pr == f"{ENDPOINT}/someone/tok/discussions/1" and fake_hub.commits[-1]["ref"] == "refs/pr/1"
    assert json.loads(fake_hub.files("someone/tok")["tokenizer_config.json"])["n_bins"] == tok.config.n_bins


def test_cache_dir_local_files_only_and_force_download(fake_hub, tmp_path):
    tok = fitted_tokenizer("bin")
    tok.push_to_hub("someone/tok")
    cache = tmp_path / "my_cache"
    with pytest.raises(FileNotFoundError, match="could not be fetched"):
        ActionTokenizer.from_pretrained("someone/tok", cache_dir=cache, local_files_only=True)
    assert not any(m == "GET" and "/resolve/" in p for m, p in fake_hub.requests)  # nothing downloaded
    ActionTokenizer.from_pretrained("someone/tok", cache_dir=cache, token="hf_read")
    assert "hf_read" in fake_hub.tokens
    assert list(cache.glob("models--someone--tok/snapshots/*/tokenizer_config.json"))
    n_get = sum(m == "GET" and "/resolve/" in p for m, p in fake_hub.requests)
    assert n_get == 3
    # Cached: local_files_only loads with no request at all.
    before = len(fake_hub.requests)
    cached = ActionTokenizer.from_pretrained("someone/tok", cache_dir=cache, local_files_only=True)
    assert len(fake_hub.requests) == before and cached.vocab_size == tok.vocab_size
    ActionTokenizer.from_pretrained("someone/tok", cache_dir=cache, force_download=True)
    assert sum(m == "GET" and "/resolve/" in p for m, p in fake_hub.requests) == 2 * n_get


def test_a_missing_repo_or_revision_is_named(fake_hub):
    with pytest.raises(FileNotFoundError, match="'someone/none'.*could not be fetched"):
        ActionTokenizer.from_pretrained("someone/none")
    fitted_tokenizer("bin").push_to_hub("someone/tok")
    with pytest.raises(FileNotFoundError, match="at revision 'nope'"):
        ActionTokenizer.from_pretrained("someone/tok", revision="nope")


def test_extra_files_go_in_the_same_commit_and_clashes_are_refused(fake_hub, tmp_path):
    tok = fitted_tokenizer("bin")
    (tmp_path / "m.json").write_text('{"heldout": {"l1": 0.5}}')
    tok.push_to_hub("someone/tok", extra_files={"metrics.json": tmp_path / "m.json"})
    assert fake_hub.commits[-1]["files"] == [
        "README.md",
        "metrics.json",
        "model.safetensors",
        "tokenizer_config.json",
    ]
    assert fake_hub.files("someone/tok")["metrics.json"] == b'{"heldout": {"l1": 0.5}}'
    n = len(fake_hub.commits)
    with pytest.raises(ValueError, match="README.md"):
        tok.push_to_hub("someone/tok", extra_files={"README.md": tmp_path / "m.json"})
    with pytest.raises(ValueError, match="plain file names"):
        tok.push_to_hub("someone/tok", extra_files={"sub/m.json": tmp_path / "m.json"})
    with pytest.raises(FileNotFoundError, match="no such file"):
        tok.push_to_hub("someone/tok", extra_files={"x.json": tmp_path / "missing.json"})
    assert len(fake_hub.commits) == n


def test_the_pushed_card_parses_with_the_hub_metadata(fake_hub):
    tok = fitted_tokenizer("vqvae")
    metrics = {
        "tokenizer_type": "salt",
        "heldout_episodes": 3,
        "heldout": {"l1": 0.123456, "token_usage": 0.5},
    }
    metrics["heldout"].update({"usage/g0": 0.25, "usage/g10": 1.0, "usage/g2": 0.75})
    train_config = {
        "dataset": {"repo_id": "someone/bridge"},
        "tokenizer": {"type": "salt", "align": {"lm": "Qwen/Qwen2.5-0.5B"}},
    }
    card = tok.model_card(metrics, train_config, repo_id="someone/salt", has_curves=True)
    tok.push_to_hub("someone/salt", card=card)
    pushed = ModelCard(fake_hub.files("someone/salt")["README.md"].decode())
    data = pushed.data.to_dict()
    assert data["license"] == "apache-2.0" and data["library_name"] == "lerobot"
    assert data["datasets"] == ["someone/bridge"] and data["base_model"] == "Qwen/Qwen2.5-0.5B"
    assert {"lerobot", "action-tokenizer", "salt", "vqvae"} <= set(data["tags"])
    assert data["tokens_per_chunk"] == 7.0 and data["bits_per_timestep"] == 7.0 and data["vocab_size"] == 256
    text = pushed.text
    assert "| held-out L1 (normalized units, 3 episodes) | 0.1235 |" in text
    assert "| code usage (fraction of ids used on held-out chunks) | 0.500 |" in text
    assert "| per-group code usage | 0.250, 0.750, 1.000 |" in text  # groups in numeric order
    assert (
        "pip install lerobot_policy_salt" in text
        and 'ActionTokenizer.from_pretrained("someone/salt")' in text
    )
    assert "training_curves.png" in text


def test_default_card_of_a_local_run_has_no_hub_dataset_or_local_lm(tmp_path):
    tok = fitted_tokenizer("vqvae")
    train_config = {
        "dataset": {"repo_id": "local/synthetic"},
        "tokenizer": {"type": "salt", "align": {"lm": str(tmp_path / "lm")}},
    }
    data = tok.model_card({"tokenizer_type": "salt"}, train_config).data.to_dict()
    assert "datasets" not in data and "base_model" not in data  # neither is a Hub id
    bare = tok.model_card()
    assert (
        "No training metrics were recorded" in bare.text
        and bare.data.to_dict()["tokenizer_family"] == "vqvae"
    )


# ------------------------------------------------------------------------------ the training CLI's upload
def _train_cfg(root, out, *extra):
    import draccus

    from lerobot_salt.tokenizers.training import TrainTokenizerConfig

    args = [
        "--dataset.repo_id=local/salt_tok_test", f"--dataset.root={root}", f"--output_dir={out}",
        "--tokenizer.type=vqvae", "--tokenizer.latent_dim=16", "--tokenizer.codebook_size=16",
        "--tokenizer.encoder_hidden=[32]", "--steps=4", "--batch_size=2", "--eval_freq=2", "--save_freq=0",
        "--log_freq=1", "--push_to_hub=true", *extra,
    ]  # fmt: skip
    return draccus.parse(TrainTokenizerConfig, args=args)


@pytest.fixture(scope="module")
def tok_dataset(tmp_path_factory):
    from tests.tokenizers._data import build_lerobot_dataset, synthetic_episodes

    root = tmp_path_factory.mktemp("hub_ds") / "ds"
    build_lerobot_dataset(root, synthetic_episodes(n_episodes=6, length=20))
    return root


def test_train_cli_uploads_artifact_metrics_curves_and_config_in_one_commit(fake_hub, tok_dataset, tmp_path):
    from lerobot_salt.tokenizers.training import run

    out = tmp_path / "run"
    final = run(_train_cfg(tok_dataset, out, "--hub_repo_id=someone/vq", "--hub_revision=exp1",
                           "--hub_commit_message=tiny vq"))  # fmt: skip
    (commit,) = fake_hub.commits
    assert (commit["ref"], commit["summary"]) == ("exp1", "tiny vq")
    assert commit["files"] == sorted(
        ["README.md", "model.safetensors", "tokenizer_config.json", "metrics.json", "training_curves.png",
         "train_config.json"]
    )  # fmt: skip
    files = fake_hub.files("someone/vq", "exp1")
    assert files["training_curves.png"] == (out / "training_curves.png").read_bytes()
    assert files["model.safetensors"] == (out / "tokenizer" / "model.safetensors").read_bytes()
    pushed = json.loads(files["metrics.json"])
    assert pushed["heldout"] == json.loads((out / "metrics.json").read_text())["heldout"]
    config = json.loads(files["train_config.json"])
    assert config["hub_repo_id"] == "someone/vq" and config["steps"] == 4
    card = ModelCard(files["README.md"].decode())
    assert f"| {pushed['heldout']['l1']:.4f} |" in card.text and 'from_pretrained("someone/vq")' in card.text
    assert final["hub_commit"].endswith(fake_hub.repos["someone/vq"]["exp1"]["sha"])
    # The local artifact's card carries the same metrics (with the directory placeholder in the snippet).
    local_card = ModelCard.load(out / "tokenizer" / "README.md")
    assert f"| {pushed['heldout']['l1']:.4f} |" in local_card.text
    assert ActionTokenizer.from_pretrained("someone/vq", revision="exp1").vocab_size == 16


def test_deprecated_repo_id_still_uploads_with_a_warning(fake_hub, tok_dataset, tmp_path):
    from lerobot_salt.tokenizers.training import run

    with pytest.warns(FutureWarning, match="--hub_repo_id"):
        cfg = _train_cfg(tok_dataset, tmp_path / "a", "--repo_id=someone/old", "--hub_create_pr=false")
    assert cfg.hub_repo_id == "someone/old"
    run(cfg)
    assert fake_hub.commits[-1]["repo"] == "someone/old"
    from lerobot_salt.tokenizers.training import TokenizerDatasetConfig, TrainTokenizerConfig

    data = TokenizerDatasetConfig(repo_id="local/salt_tok_test", root=str(tok_dataset))
    with pytest.raises(ValueError, match="--repo_id=someone/a and --hub_repo_id=someone/b disagree"):
        TrainTokenizerConfig(data, output_dir=tmp_path / "b", repo_id="someone/a", hub_repo_id="someone/b")
    with pytest.raises(ValueError, match="--push_to_hub=true needs --hub_repo_id"):
        TrainTokenizerConfig(data, output_dir=tmp_path / "c", push_to_hub=True)


def test_train_cli_can_open_a_pull_request(fake_hub, tok_dataset, tmp_path):
    from lerobot_salt.tokenizers.training import run

    fitted_tokenizer("bin").push_to_hub("someone/vq")  # the repo exists, with a main branch
    final = run(_train_cfg(tok_dataset, tmp_path / "run", "--hub_repo_id=someone/vq", "--hub_create_pr=true"))
    assert final["hub_commit"] == f"{ENDPOINT}/someone/vq/discussions/1"
    assert fake_hub.commits[-1]["ref"] == "refs/pr/1"
    assert (
        json.loads(fake_hub.files("someone/vq")["tokenizer_config.json"])["type"] == "bin"
    )  # main untouched


def test_a_pushed_tokenizer_is_what_salt_minivla_loads_by_repo_id(fake_hub):
    """``--policy.action_tokenizer=<repo id>`` goes through the same download."""
    from lerobot_salt.policies.salt_minivla.modeling_salt_minivla import load_action_tokenizer

    tok = fitted_tokenizer("fast")
    tok.push_to_hub("someone/fast-tok")
    loaded = load_action_tokenizer("someone/fast-tok")
    x = normalized_chunks(tok, 2)[:16]
    assert torch.equal(loaded.encode(x).ids, tok.encode(x).ids)
    assert loaded.config_dict() == tok.config_dict()
