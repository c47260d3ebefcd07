import json
import math
import os
import shutil
import stat
from pathlib import Path

import draccus
import pytest
import torch
from safetensors.torch import load_file
from torch import nn

from lerobot_salt.tokenizers import base as tokenizer_base
from lerobot_salt.tokenizers import training
from lerobot_salt.tokenizers.base import ActionTokenizer
from lerobot_salt.tokenizers.training import (
    TokenizerDatasetConfig,
    TrainTokenizerConfig,
    episode_batch_indices,
    run,
)
from lerobot_salt.tokenizers.vqvae import ReconstructionObjective, VQVAEConfig, VQVAETokenizer
from tests.scripts.conftest import cli, tiny_vq_flags

REPO = Path(__file__).resolve().parents[2]


def tiny_cfg(root, out, steps, **kw) -> TrainTokenizerConfig:
    tok = VQVAEConfig(
        latent_dim=16, encoder_hidden=[32], num_quantizers=3, codebook_size=16, threshold_dead_code=0.3
    )
    fields = {"batch_size": 4, "log_freq": 2, "eval_freq": 4, "save_freq": 4, "seed": 7, **kw}
    return TrainTokenizerConfig(
        dataset=TokenizerDatasetConfig(repo_id="local/bridge_like", root=str(root)),
        tokenizer=tok,
        output_dir=out,
        steps=steps,
        **fields,
    )


def checkpoint_state(out: Path, step: int) -> dict[str, torch.Tensor]:
    return load_file(str(out / "checkpoints" / f"{step:06d}" / "model.safetensors"))


def assert_same_state(a: dict, b: dict):
    assert set(a) == set(b)
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.fixture(scope="module")
def straight_run(dataset_root, tmp_path_factory):
    """8 steps in one go (checkpoints at 4 and 8): the reference for resume tests."""
    out = tmp_path_factory.mktemp("straight") / "run"
    run(tiny_cfg(dataset_root, out, steps=8))
    return out


def test_cli_trains_a_vqvae_and_writes_every_artifact(dataset_root, tmp_path, monkeypatch, caplog):
    out = tmp_path / "vq"
    final = cli(
        monkeypatch,
        *tiny_vq_flags(dataset_root, out, steps=6, save_freq=3, extra=("--collapse_perplexity=1000",)),
    )
    tok = ActionTokenizer.from_pretrained(out / "tokenizer")
    assert isinstance(tok, VQVAETokenizer) and tok.config.latent_dim == 16
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["tokenizer_type"] == "vqvae" and metrics["train_episodes"] == 18
    assert metrics["bits_per_timestep"] == pytest.approx(3 * math.log2(16) / 8)
    held = metrics["heldout"]
    assert 0 < held["l1"] < 2 and held["valid_fraction"] == 1.0
    assert {"perplexity/g0", "usage/g2", "token_perplexity"} <= set(held)
    assert [r["step"] for r in metrics["history"]["train"]] == [2, 4, 6]
    assert [r["step"] for r in metrics["history"]["val"]] == [3, 6]
    assert {"recon_l1", "commit_loss", "perplexity/g0"} <= set(metrics["history"]["train"][0])
    assert final["heldout"] == held
    # The saved tokenizer scores what metrics.json says.
    assert (out / "training_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "checkpoints" / "last").resolve().name == "000006"
    assert sorted(p.name for p in (out / "checkpoints" / "000006").iterdir()) == [
        "model.safetensors",
        "optimizer.safetensors",
        "rng_state.json",
        "train_config.json",
        "training_state.json",
    ]
    state = checkpoint_state(out, 6)
    assert {"tokenizer.rvq.cluster_size", "tokenizer.rvq.embed_avg", "tokenizer.rvq.initted"} <= set(state)
    assert "codebook collapse guard: group 0" in caplog.text  # threshold 1000 cannot be met
    # An existing run is never overwritten silently.
    with pytest.raises(FileExistsError, match="--resume=true"):
        run(tiny_cfg(dataset_root, out, steps=6))


def test_resume_is_exact(dataset_root, straight_run, tmp_path):
    out = tmp_path / "resumed"
    run(tiny_cfg(dataset_root, out, steps=4))
    assert_same_state(checkpoint_state(out, 4), checkpoint_state(straight_run, 4))
    run(tiny_cfg(dataset_root, out, steps=8, resume=True))
    assert_same_state(checkpoint_state(out, 8), checkpoint_state(straight_run, 8))
    opt_a = load_file(str(out / "checkpoints/000008/optimizer.safetensors"))
    opt_b = load_file(str(straight_run / "checkpoints/000008/optimizer.safetensors"))
    assert {k.split(".")[1] for k in opt_b} == {"step", "exp_avg", "exp_avg_sq"}  # AdamW's state, every param
    assert_same_state(opt_a, opt_b)
    a = ActionTokenizer.from_pretrained(out / "tokenizer").state_dict()
    assert_same_state(a, ActionTokenizer.from_pretrained(straight_run / "tokenizer").state_dict())
    # 8 steps of 4 episodes over 18 train episodes cross an epoch boundary and re-seed dead codes, so this
    # also checks the batch order and the RNG state; a second resume with other tokenizer settings refuses.
    bad = tiny_cfg(dataset_root, out, steps=9, resume=True)
    bad.tokenizer.decay = 0.5
    with pytest.raises(ValueError, match=r"--tokenizer differs.*'decay': \(0.8, 0.5\)"):
        run(bad)
    # So does a resume with another seed, batch size or learning rate (each named), before any step.
    for field, value, saved in [
        ("seed", 8, 7),
        ("batch_size", 5, 4),
        ("lr", 1e-3, 3e-3),
        ("warmup_steps", 0, 100),
    ]:
        with pytest.raises(ValueError, match=rf"--{field} differ .*'{field}': \({saved}, {value}\)"):
            run(tiny_cfg(dataset_root, out, steps=9, resume=True, **{field: value}))
    assert (out / "checkpoints" / "last").resolve().name == "000008"


def test_crash_during_save_keeps_last_complete_checkpoint(dataset_root, straight_run, tmp_path, monkeypatch):
    out = tmp_path / "crashed"
    real_save = training.save_optimizer_state

    def crashing_save(optimizer, path):
        if "000008" in str(path):
            raise RuntimeError("simulated crash while writing the step-8 checkpoint")
        return real_save(optimizer, path)

    monkeypatch.setattr(training, "save_optimizer_state", crashing_save)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run(tiny_cfg(dataset_root, out, steps=8))
    monkeypatch.setattr(training, "save_optimizer_state", real_save)
    ckpts = out / "checkpoints"
    assert (ckpts / "last").resolve().name == "000004"
    assert sorted(p.name for p in ckpts.iterdir()) == ["000004", "last"]
    # A hard kill (no cleanup) leaves a partial directory behind; resuming ignores it.
    (ckpts / ".000008.partial-killed").mkdir()
    (ckpts / ".000008.partial-killed" / "model.safetensors").write_bytes(b"truncated")
    run(tiny_cfg(dataset_root, out, steps=8, resume=True))
    assert (ckpts / "last").resolve().name == "000008"
    assert_same_state(checkpoint_state(out, 8), checkpoint_state(straight_run, 8))


def test_a_fitted_artifact_is_never_overwritten_without_overwrite(dataset_root, tmp_path, monkeypatch):
    out = tmp_path / "fitted"
    data = ["--dataset.repo_id=local/bridge_like", f"--dataset.root={dataset_root}", f"--output_dir={out}"]
    cli(monkeypatch, *data, "--tokenizer.type=bin", "--tokenizer.n_bins=32")
    saved = {p.name: p.read_bytes() for p in (out / "tokenizer").iterdir()}
    metrics = (out / "metrics.json").read_bytes()
    for again in (["--tokenizer.type=fast"], ["--tokenizer.type=bin"]):  # another type, or the same one
        with pytest.raises(FileExistsError, match=r"holds a 'bin' tokenizer .*--overwrite=true"):
            cli(monkeypatch, *data, *again)
    assert {p.name: p.read_bytes() for p in (out / "tokenizer").iterdir()} == saved
    assert (out / "metrics.json").read_bytes() == metrics
    with pytest.raises(ValueError, match="'bin' is fitted in one pass"):  # nothing to resume
        cli(monkeypatch, *data, "--tokenizer.type=bin", "--resume=true")
    with pytest.raises(ValueError, match="pass only one"):
        cli(monkeypatch, *data, "--tokenizer.type=bin", "--resume=true", "--overwrite=true")
    cli(monkeypatch, *data, "--tokenizer.type=bin", "--tokenizer.n_bins=64", "--overwrite=true")
    assert ActionTokenizer.from_pretrained(out / "tokenizer").config.n_bins == 64
    assert json.loads((out / "metrics.json").read_text())["vocab_size"] == 64
    # Checkpoints are never replaced by --overwrite.
    (out / "checkpoints" / "000004").mkdir(parents=True)
    (out / "checkpoints" / "last").symlink_to("000004")
    with pytest.raises(FileExistsError, match="--overwrite=true never replaces checkpoints"):
        cli(monkeypatch, *data, "--tokenizer.type=bin", "--overwrite=true")


class CodeOnLoad:
    """A pickle payload: unpickling it runs ``exec``, which writes the sentinel file."""

    def __init__(self, sentinel: Path):
        self.sentinel = sentinel

    def __reduce__(self):
        return (exec, (f"open({str(self.sentinel)!r}, 'w').write('ran')",))


PICKLED = {  # checkpoint files replaced by a pickle -> the refusal
    "legacy": (["optimizer.pt", "rng_state.pt"], "are pickles .* never loaded"),  # an older lerobot-salt's
    "optimizer": (["optimizer.safetensors"], "not a readable optimizer checkpoint"),
    "rng": (["rng_state.json"], "not a readable RNG state"),
}


@pytest.mark.parametrize("case", sorted(PICKLED))
def test_resume_never_unpickles_a_checkpoint(dataset_root, tmp_path, case):
    out = tmp_path / "run"
    run(tiny_cfg(dataset_root, out, steps=4))
    ckpt, sentinel = out / "checkpoints" / "000004", tmp_path / "payload_ran"
    names, match = PICKLED[case]
    if case == "legacy":
        (ckpt / "optimizer.safetensors").unlink()
        (ckpt / "rng_state.json").unlink()
    for name in names:
        torch.save({"state": CodeOnLoad(sentinel)}, ckpt / name)
    with pytest.raises(ValueError, match=match):
        run(tiny_cfg(dataset_root, out, steps=6, resume=True))
    assert not sentinel.exists()  # the payload never ran


def test_rng_state_round_trips_exactly_through_json():
    import random

    import numpy as np

    torch.manual_seed(3), np.random.seed(4), random.seed(5)
    saved = json.loads(json.dumps(training.rng_state()))
    expected = (torch.rand(5), np.random.rand(5), [random.random() for _ in range(5)], np.random.randn(3))
    torch.manual_seed(0), np.random.seed(0), random.seed(0)
    training.set_rng_state(saved)
    got = (torch.rand(5), np.random.rand(5), [random.random() for _ in range(5)], np.random.randn(3))
    assert torch.equal(got[0], expected[0]) and np.array_equal(got[1], expected[1]) and got[2] == expected[2]
    assert np.array_equal(got[3], expected[3])


def test_no_module_loads_pickles_with_weights_only_false():
    repo_sources = [*REPO.glob("lerobot_salt/**/*.py"), *REPO.glob("benchmarks/**/*.py")]
    assert repo_sources
    unsafe = "weights_only=" + "False"
    assert [str(p) for p in repo_sources if unsafe in p.read_text()] == []


def test_a_dangling_last_link_gets_one_message_with_or_without_resume(dataset_root, straight_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(straight_run, out, symlinks=True)
    ckpts = out / "checkpoints"
    shutil.rmtree(ckpts / "000008")  # `last` -> 000008 now dangles; 000004 is complete
    for resume in (True, False):
        with pytest.raises(
            FileNotFoundError, match=r"last points to '000008', which does not exist; .*ln -sfn 000004"
        ):
            run(tiny_cfg(dataset_root, out, steps=8, resume=resume))
    (ckpts / "last").unlink()
    (ckpts / "last").symlink_to("000004")  # what the message says to do
    run(tiny_cfg(dataset_root, out, steps=8, resume=True))
    assert_same_state(checkpoint_state(out, 8), checkpoint_state(straight_run, 8))
    shutil.rmtree(ckpts / "000004")
    shutil.rmtree(ckpts / "000008")  # nothing complete left
    for resume in (True, False):
        with pytest.raises(FileNotFoundError, match="no complete checkpoint is left: remove the link"):
            run(tiny_cfg(dataset_root, out, steps=8, resume=resume))


def test_checkpoint_modes_follow_the_umask(straight_run):
    umask = os.umask(0o022)
    os.umask(umask)
    ckpt = straight_run / "checkpoints" / "000008"
    assert stat.S_IMODE(ckpt.stat().st_mode) == 0o777 & ~umask  # not mkdtemp's 0700
    assert {stat.S_IMODE(p.stat().st_mode) for p in ckpt.iterdir()} == {0o666 & ~umask}  # not 0600


def test_resume_without_checkpoint_fails(dataset_root, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        run(tiny_cfg(dataset_root, tmp_path / "none", steps=2, resume=True))


class ObjectiveWithFrozenPart(ReconstructionObjective):
    """A plug-in objective: reconstruction plus a frozen module that must stay out of checkpoints."""

    def __init__(self, tokenizer, episodes):
        super().__init__(tokenizer)
        self.frozen = nn.Linear(3, 3).requires_grad_(False)
        self.n_tasks = len({e.task for e in episodes})

    def loss(self, batch):
        loss, metrics = super().loss(batch)
        return loss, {
            **metrics,
            "episodes_in_batch": float(batch.num_episodes),
            "n_tasks": float(self.n_tasks),
        }


def test_objectives_are_pluggable_and_frozen_weights_not_checkpointed(dataset_root, tmp_path, monkeypatch):
    monkeypatch.setattr(
        VQVAEConfig, "make_objective", lambda cfg, tok, eps: ObjectiveWithFrozenPart(tok, eps)
    )
    out = tmp_path / "plug"
    metrics = run(tiny_cfg(dataset_root, out, steps=4))
    row = metrics["history"]["train"][-1]
    assert row["episodes_in_batch"] == 4.0 and row["n_tasks"] == 4.0
    state = checkpoint_state(out, 4)
    assert not any(k.startswith("frozen.") for k in state) and "tokenizer.rvq.codebooks" in state
    run(tiny_cfg(dataset_root, out, steps=6, resume=True))  # restores without the frozen weights
    assert (out / "checkpoints" / "last").resolve().name == "000006"


@pytest.mark.parametrize("name", ["bin", "fast", "vqvae"])
def test_ready_configs_run(name, dataset_root, tmp_path, monkeypatch):
    out = tmp_path / name
    cli(
        monkeypatch,
        f"--config_path={REPO / 'configs' / 'tokenizer' / f'{name}.json'}",
        "--dataset.repo_id=local/bridge_like",
        f"--dataset.root={dataset_root}",
        "--steps=2",
        f"--output_dir={out}",
    )
    tok = ActionTokenizer.from_pretrained(out / "tokenizer")
    assert tok.config.type == name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["heldout"]["valid_fraction"] == 1.0 and metrics["heldout"]["l1"] < 1.0
    if name == "bin":  # 256 uniform bins: error at most half a bin (1/256) on every real value
        assert metrics["heldout"]["l1"] < 1 / 256 and metrics["tokens_per_chunk"] == 56
    if name == "fast":  # rate-matched to ~7 tokens per chunk on the train chunks
        assert metrics["tokens_per_chunk"] == pytest.approx(7.0, rel=0.05)


class FakeHfApi:
    calls: list = []

    def __init__(self, token=None):
        self.token = token

    def create_repo(self, repo_id, private=None, exist_ok=False, repo_type=None):
        FakeHfApi.calls.append(("create_repo", repo_id, private, exist_ok, repo_type))

    def upload_folder(self, repo_id, folder_path, commit_message=None):
        files = {p.name: p.read_bytes() for p in Path(folder_path).iterdir()}
        FakeHfApi.calls.append(("upload_folder", repo_id, files, commit_message))
        return f"https://huggingface.co/{repo_id}/commit/abc123"


def test_push_to_hub_uploads_the_artifact(dataset_root, tmp_path, monkeypatch):
    FakeHfApi.calls = []
    monkeypatch.setattr(tokenizer_base, "HfApi", FakeHfApi)
    out = tmp_path / "pushed"
    final = cli(
        monkeypatch,
        "--dataset.repo_id=local/bridge_like",
        f"--dataset.root={dataset_root}",
        "--tokenizer.type=bin",
        "--push_to_hub=true",
        "--repo_id=someone/bin-tokenizer",
        "--private=true",
        f"--output_dir={out}",
    )
    (create, upload) = FakeHfApi.calls
    assert create == ("create_repo", "someone/bin-tokenizer", True, True, "model")
    assert upload[1] == "someone/bin-tokenizer" and final["hub_commit"].endswith("abc123")
    files = upload[2]
    # A fitted type has no curves; metrics.json and the run's config go with the artifact in one commit.
    assert set(files) == {
        "tokenizer_config.json", "model.safetensors", "README.md", "metrics.json", "train_config.json"
    }  # fmt: skip
    assert json.loads(files["tokenizer_config.json"])["type"] == "bin"
    assert files["model.safetensors"] == (out / "tokenizer" / "model.safetensors").read_bytes()
    pushed_metrics = json.loads(files["metrics.json"])
    assert pushed_metrics["heldout"] == json.loads((out / "metrics.json").read_text())["heldout"]
    assert json.loads(files["train_config.json"])["hub_repo_id"] == "someone/bin-tokenizer"
    with pytest.raises(ValueError, match="--hub_repo_id"):
        tiny_cfg(dataset_root, tmp_path / "x", steps=1, push_to_hub=True)


def test_episode_batches_are_a_pure_function_of_seed_and_step():
    n, bs = 10, 4
    epoch0 = [i for s in range(2) for i in episode_batch_indices(n, bs, s, seed=5)]
    # Two full batches per epoch, 8 distinct episodes: the first 8 of randperm(10, seed 5 + 0).
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(5)).tolist()
    assert epoch0 == perm[:8]
    assert (
        episode_batch_indices(n, bs, 2, seed=5)
        == torch.randperm(n, generator=torch.Generator().manual_seed(6)).tolist()[:4]
    )
    assert episode_batch_indices(n, bs, 3, seed=5) == episode_batch_indices(n, bs, 3, seed=5)
    assert episode_batch_indices(3, bs, 7, seed=5) and sorted(episode_batch_indices(3, bs, 7, seed=5)) == [
        0,
        1,
        2,
    ]
    assert training.CHECKPOINTS_DIR == "checkpoints"


def test_help_renders(monkeypatch, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli(monkeypatch, "--tokenizer.type=vqvae", "--help")
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "--dataset.root" in out and "--tokenizer.latent_dim" in out and "--resume" in out


def test_stats_quantile_zero_bounds_the_normalization_by_min_max(dataset_root, tmp_path, monkeypatch):
    out = tmp_path / "minmax"
    data = ["--dataset.repo_id=local/bridge_like", f"--dataset.root={dataset_root}", f"--output_dir={out}"]
    cli(monkeypatch, *data, "--tokenizer.type=bin", "--tokenizer.n_bins=32", "--tokenizer.stats_quantile=0")
    tok = ActionTokenizer.from_pretrained(out / "tokenizer")
    assert tok.config.stats_quantile == 0.0
    ds = training.TokenizerDatasetConfig("local/bridge_like", str(dataset_root))
    cfg = training.TrainTokenizerConfig(dataset=ds, output_dir=tmp_path / "unused")
    train, _ = training.prepare_data(cfg)  # the same by-episode split the CLI fitted on
    acts = torch.cat([torch.as_tensor(ep.actions) for ep in train]).double()
    torch.testing.assert_close(tok.stats.q01[:6].double(), acts[:, :6].min(0).values, rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(tok.stats.q99[:6].double(), acts[:, :6].max(0).values, rtol=1e-6, atol=1e-7)
    # An artifact written before the field existed loads with the q01 / q99 bounds it was made with.
    raw = json.loads((out / "tokenizer" / "tokenizer_config.json").read_text())
    raw.pop("stats_quantile")
    (out / "tokenizer" / "tokenizer_config.json").write_text(json.dumps(raw))
    assert ActionTokenizer.from_pretrained(out / "tokenizer").config.stats_quantile == 0.01
    with pytest.raises(draccus.utils.ParsingError) as err:
        cli(monkeypatch, *data, "--tokenizer.type=bin", "--tokenizer.stats_quantile=0.5", "--overwrite=true")
    assert "stats_quantile must be in [0, 0.5)" in str(err.value.__cause__ or err.value)
