"""Every script in ``examples/`` runs, in-process, on tiny offline data and models the suite builds itself.

Each example is loaded from its file and its ``main(argv)`` called with the flags a user would pass; the
assertions check what it returns / writes against direct computations.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from lerobot_salt.tokenizers import ActionTokenizer

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load_example(name: str):
    """The example script ``examples/<name>.py`` as a module (its ``main`` not yet run)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quickstart_trains_saves_round_trips_and_probes(synthetic_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "quickstart"
    summary = load_example("1_tokenizer_quickstart").main(
        [
            f"--dataset_repo_id={synthetic_dataset.repo_id}",
            f"--dataset_root={synthetic_dataset.root}",
            f"--output_dir={out}",
            "--steps=20",
            "--latent_dim=16",
            "--codebook_size=16",
            "--probe_epochs=2",
            "--probe_folds=2",
        ]
    )
    # The saved artifact reproduces the printed ids of the dataset's first chunk.
    tok = ActionTokenizer.from_pretrained(out / "tokenizer")
    ds = LeRobotDataset(synthetic_dataset.repo_id, root=synthetic_dataset.root)
    raw = torch.stack([ds[i]["action"] for i in range(8)])[None]  # episode 0 is longer than 8 frames
    assert summary["ids"] == tok.encode(tok.normalize(raw)).ids[0].tolist() and len(summary["ids"]) == 7
    recon = tok.unnormalize(tok.decode(tok.encode(tok.normalize(raw)).ids).actions)
    assert summary["chunk_raw_l1"] == pytest.approx((recon - raw).abs().mean().item(), rel=1e-5)
    metrics = json.loads((out / "metrics.json").read_text())
    assert summary["metrics"]["heldout"] == metrics["heldout"] and metrics["tokens_per_chunk"] == 7.0
    from collections import Counter

    from lerobot_salt.data.verbs import VerbLabels

    counts = Counter(VerbLabels.load(synthetic_dataset.root).episodes.values())
    kept = {verb: n for verb, n in counts.items() if n >= 2}  # verbs with >= --probe_folds episodes
    probe = summary["probe"]
    assert sorted(probe["classes"]) == sorted(kept) and probe["n_episodes"] == sum(kept.values())
    assert sum(map(sum, probe["confusion"])) == sum(kept.values())
    assert json.loads((out / "quickstart.json").read_text())["ids"] == summary["ids"]


# ------------------------------------------------------------------------------------------ 2: the Hub
@pytest.fixture(scope="module")
def trained_vqvae(synthetic_dataset, tmp_path_factory) -> Path:
    """A tiny VQ-VAE run directory (tokenizer/, metrics.json, training_curves.png) on the synthetic fixture."""
    import draccus

    from lerobot_salt.tokenizers.training import TrainTokenizerConfig, run

    out = tmp_path_factory.mktemp("vqvae_run")
    args = [
        f"--dataset.repo_id={synthetic_dataset.repo_id}", f"--dataset.root={synthetic_dataset.root}",
        f"--output_dir={out}", "--tokenizer.type=vqvae", "--tokenizer.latent_dim=16", "--tokenizer.codebook_size=16",
        "--tokenizer.encoder_hidden=[32]", "--steps=8", "--batch_size=4", "--eval_freq=4", "--save_freq=0",
        "--log_freq=2",
    ]  # fmt: skip
    run(draccus.parse(TrainTokenizerConfig, args=args))
    return out


@pytest.mark.parametrize("mode", ["main", "branch", "pr"])
def test_hub_example_pushes_and_loads_back_by_repo_id(mode, trained_vqvae, fake_hub, tmp_path):
    flags = {"main": [], "branch": ["--revision=v1"], "pr": ["--create_pr"]}[mode]
    if mode == "pr":  # a PR needs an existing repo: a first push to main
        ActionTokenizer.from_pretrained(trained_vqvae / "tokenizer").push_to_hub("someone/vq")
    out = load_example("2_tokenizer_hub").main(
        [f"--tokenizer_dir={trained_vqvae / 'tokenizer'}", "--hub_repo_id=someone/vq", "--private",
         f"--cache_dir={tmp_path / 'cache'}", *flags]
    )  # fmt: skip
    assert out["same_ids"] and out["same_state"]
    assert out["uploaded_extra"] == ["metrics.json", "training_curves.png"]
    ref = {"main": "main", "branch": "v1", "pr": "refs/pr/1"}[mode]
    commit = fake_hub.commits[-1]
    assert commit["ref"] == ref
    assert commit["files"] == sorted(
        ["README.md", "model.safetensors", "tokenizer_config.json", "metrics.json", "training_curves.png"]
    )
    files = fake_hub.files("someone/vq", ref)
    assert files["metrics.json"] == (trained_vqvae / "metrics.json").read_bytes()
    assert files["model.safetensors"] == (trained_vqvae / "tokenizer" / "model.safetensors").read_bytes()
    heldout_l1 = json.loads((trained_vqvae / "metrics.json").read_text())["heldout"]["l1"]
    assert f"| {heldout_l1:.4f} |" in files["README.md"].decode()
    # The download went to the example's --cache_dir.
    assert list((tmp_path / "cache").glob("models--someone--vq/snapshots/*/model.safetensors"))


# ----------------------------------------------------------------------- 3: the step in your pipeline
def test_processor_step_example_tokens_equal_direct_encoding(trained_vqvae, synthetic_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = load_example("3_processor_step_in_pipeline").main(
        [f"--tokenizer_dir={trained_vqvae / 'tokenizer'}", f"--dataset_repo_id={synthetic_dataset.repo_id}",
         f"--dataset_root={synthetic_dataset.root}", f"--output_dir={tmp_path / 'pipe'}", "--batch_size=8",
         "--num_batches=3"]
    )  # fmt: skip
    tok = ActionTokenizer.from_pretrained(trained_vqvae / "tokenizer")
    ds = LeRobotDataset(
        synthetic_dataset.repo_id,
        root=synthetic_dataset.root,
        delta_timestamps={"action": [i / ds_fps(synthetic_dataset) for i in range(8)]},
    )
    raw = torch.stack([ds[i]["action"] for i in range(24)])  # the 3 batches of 8, unshuffled
    ids = tok.encode(tok.normalize(raw)).ids
    assert torch.equal(out["first"]["tokens"], ids[:8]) and bool(out["first"]["mask"].all())
    assert torch.equal(out["usage"], torch.bincount(ids.flatten(), minlength=tok.vocab_size))
    assert out["reloaded_same"]
    assert "my_action_pipeline.json" in out["saved"]
    assert any(name.endswith("salt_action_tokenizer.safetensors") for name in out["saved"])


def ds_fps(synthetic_dataset) -> int:
    return json.loads((synthetic_dataset.root / "meta" / "info.json").read_text())["fps"]


# ------------------------------------------------------------------------ 4: swap a policy's tokenizer
@pytest.fixture(scope="module")
def saved_bin_policy(tiny_lm_dir, tmp_path_factory):
    """A tiny salt_minivla with a Bin tokenizer saved as a pretrained_model dir, and a VQ-VAE to swap in."""
    import draccus

    from lerobot_salt.policies.salt_minivla.backbones import build_tiny_vision_towers
    from lerobot_salt.tokenizers.training import TrainTokenizerConfig, run
    from tests.policies.conftest import REPO_ID, build_policy_dataset, make_tiny_policy

    base = tmp_path_factory.mktemp("swap")
    root = build_policy_dataset(base / "dataset")
    vision = build_tiny_vision_towers(base / "vision", seed=0)
    toks = {}
    for name, extra in {
        "bin": ["--tokenizer.type=bin", "--tokenizer.n_bins=32"],
        "vqvae": ["--tokenizer.type=vqvae", "--tokenizer.latent_dim=16", "--tokenizer.codebook_size=16",
                  "--tokenizer.encoder_hidden=[32]", "--steps=4", "--batch_size=4"],
    }.items():  # fmt: skip
        cfg = draccus.parse(
            TrainTokenizerConfig,
            args=[f"--dataset.repo_id={REPO_ID}", f"--dataset.root={root}", f"--output_dir={base / name}",
                  "--eval_freq=0", "--save_freq=0", *extra],
        )  # fmt: skip
        run(cfg)
        toks[name] = base / name / "tokenizer"
    policy, pre, post, ds = make_tiny_policy("bin", root, toks, vision, tiny_lm_dir)
    ckpt = base / "bin_policy"
    for obj in (policy, pre, post):
        obj.save_pretrained(ckpt)
    return {"ckpt": ckpt, "policy": policy, "toks": toks, "root": root, "repo_id": REPO_ID, "dataset": ds}


def test_swap_example_keeps_every_tokenizer_independent_weight(saved_bin_policy, tmp_path):
    from lerobot_salt.policies.salt_minivla import SaltMinivlaPolicy
    from lerobot_salt.policies.salt_minivla.processor_salt_minivla import load_salt_minivla_processors
    from tests.policies.conftest import fixed_batch

    s = saved_bin_policy
    out_dir = tmp_path / "swapped"
    out = load_example("4_swap_policy_tokenizer").main(
        [f"--policy_path={s['ckpt']}", f"--new_tokenizer={s['toks']['vqvae']}", f"--dataset_repo_id={s['repo_id']}",
         f"--dataset_root={s['root']}", f"--output_dir={out_dir}"]
    )  # fmt: skip
    old, new = s["policy"], out["policy"]
    vq = ActionTokenizer.from_pretrained(s["toks"]["vqvae"])
    assert new.action_tokenizer.config_dict() == vq.config_dict()
    old_state, new_state = old.state_dict(), new.state_dict()
    for key in out["copied"]:
        assert torch.equal(new_state[key], old_state[key]), key
    # Everything but the tokenizer, the action vocabulary and the embedding rows was copied as is.
    rest = {k for k in old_state if not k.startswith(("action_tokenizer.", "action_vocab."))} - set(
        out["copied"]
    )
    assert rest == set(out["text_rows"]) and rest and all("embed" in k or "lm_head" in k for k in rest)
    assert any(k.startswith("model.vision.") for k in out["copied"]) and any(
        k.startswith("model.projector.") for k in out["copied"]
    )
    start = old.model.action_vocab.start
    for key in out["text_rows"]:
        assert torch.equal(new_state[key][:start], old_state[key][:start])
        assert new_state[key].shape[0] == start + 7 * 16  # one block of 16 codes per residual group
    # The saved directory is a loadable policy whose targets are the new tokenizer's encoding.
    loaded = SaltMinivlaPolicy.from_pretrained(out_dir)
    pre, post = load_salt_minivla_processors(out_dir, device="cpu")
    batch = pre(fixed_batch(s["dataset"]))
    expected = vq.encode(vq.normalize(fixed_batch(s["dataset"])["action"])).ids
    assert torch.equal(loaded.action_targets(batch)[0], expected)
    loaded.eval()
    chunk = loaded.predict_action_chunk(batch)
    assert chunk.shape == (4, 8, 7) and bool(torch.isfinite(chunk).all())


def test_policy_card_says_how_to_install_the_plugin(saved_bin_policy, fake_hub):
    """LeRobot's generate_model_card (validated by the faked Hub's /api/validate-yaml) plus the plugin's part."""
    from huggingface_hub import ModelCard

    policy = saved_bin_policy["policy"]
    card = policy.generate_model_card("someone/bridge", "salt_minivla", None, ["mine"])
    assert ("POST", "/api/validate-yaml") in fake_hub.requests
    parsed = ModelCard(card.content)
    data = parsed.data.to_dict()
    assert {
        "lerobot",
        "robotics",
        "salt_minivla",
        "mine",
        "lerobot-salt",
        "action-tokenizer",
        "bin-tokenizer",
    } <= set(data["tags"])
    assert data["library_name"] == "lerobot" and data["datasets"] == "someone/bridge"  # LeRobot's own field
    assert "base_model" not in data  # the tiny LM is a local directory, not a Hub id
    text = parsed.text
    assert "## Requires the lerobot-salt plugin" in text and "pip install lerobot_policy_salt" in text
    assert text.index("## Requires the lerobot-salt plugin") < text.index("## Model Details")
    assert "bin** action tokenizer" in text


# ------------------------------------------------------------------------------ 5: SimplerEnv evaluation
def test_simpler_example_builds_the_lerobot_eval_command(tmp_path):
    out = load_example("5_eval_simplerenv").main(
        ["--policy_path=someone/policy", "--task=carrot", "--n_episodes=3", "--max_steps=7", "--asset_dir=/a",
         "--device=cpu", f"--output_dir={tmp_path}", "--dry_run"]
    )  # fmt: skip
    assert out["command"] == [
        "lerobot-eval", "--policy.path=someone/policy", "--env.type=simpler_widowx", "--env.task=carrot",
        "--env.episodes_per_task=3", "--eval.batch_size=1", "--eval.n_episodes=3", "--seed=1000",
        f"--output_dir={tmp_path}", "--env.max_steps=7", "--env.asset_dir=/a", "--policy.device=cpu",
    ]  # fmt: skip
    # Every flag is one LeRobot's parser accepts for the simpler_widowx env (the plugin's config).
    import draccus
    from lerobot.configs.eval import EvalPipelineConfig

    import lerobot_salt  # noqa: F401

    cfg = draccus.parse(
        EvalPipelineConfig, args=[f for f in out["command"][1:] if not f.startswith("--policy.")]
    )
    assert (cfg.env.type, cfg.env.task, cfg.env.episodes_per_task, cfg.env.max_steps) == (
        "simpler_widowx",
        "carrot",
        3,
        7,
    )
    assert (cfg.eval.n_episodes, cfg.eval.batch_size, cfg.seed) == (3, 1, 1000)


@pytest.mark.slow
@pytest.mark.sim
def test_simpler_example_runs_one_episode_of_a_salt_minivla(saved_bin_policy, tmp_path):
    from tests.envs.conftest import SHARED_ASSETS

    out = load_example("5_eval_simplerenv").main(
        [f"--policy_path={saved_bin_policy['ckpt']}", "--task=carrot", "--n_episodes=1", "--max_steps=3",
         f"--asset_dir={SHARED_ASSETS}", "--device=cpu", f"--output_dir={tmp_path / 'eval'}"]
    )  # fmt: skip
    info = out["eval_info"]
    assert list(info["per_group"]) == ["carrot"] and info["per_group"]["carrot"]["n_episodes"] == 1
    successes = info["per_task"][0]["metrics"]["successes"]
    assert len(successes) == 1 and info["overall"]["pc_success"] == 100.0 * float(successes[0])
