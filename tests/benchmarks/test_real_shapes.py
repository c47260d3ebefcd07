"""benchmarks/real_shapes.py and benchmarks/gpu_suite.py at the tiny preset on a CPU, and the real preset's shapes.

The scripts run end to end (backbones built from configs, tokenizers fitted, one policy step and one decode
per family, SALT steps in their own processes), so neither can rot on a machine without a GPU; the values
checked are the ones a shape or vocabulary bug would change: where the action rows start (after the LM's
embedding rows, not its tokenizer), how many there are, the tied LM head after the resize, the decode lengths.
"""

import json
import sys
from pathlib import Path

import pytest

from tests.envs.conftest import SHARED_ASSETS

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import gpu_suite  # noqa: E402
import real_shapes  # noqa: E402
import shapes  # noqa: E402

pytestmark = pytest.mark.slow  # three processes' imports and the tokenizer CLI: ~1-2 min on 2 loaded cores

TINY = {
    "shapes": "tiny", "num_episodes": 18, "vqvae_steps": 5, "salt_steps": 1, "salt_batch_size": 4,
    "salt_episodes": 16, "threads": 1, "device": "cpu", "dtype": "float32",
}  # fmt: skip


def test_the_real_preset_has_the_checkpoints_parameter_counts():
    counts = shapes.parameter_counts(shapes.REAL)
    # Qwen2.5-0.5B: 494,032,768 (its model card's 0.49 B); DINOv2-L/14: 304,368,640 + 4 x 1024 registers;
    # SigLIP So400m/14-224's vision tower with its pooling head.
    assert counts == {"dinov2": 304_372_736, "siglip": 427_680_704, "lm": 494_032_768}
    dino, siglip = shapes.tower_configs(shapes.REAL)
    size = shapes.REAL.image_size
    assert (size // dino.patch_size) ** 2 == (size // siglip.patch_size) ** 2 == 256  # fusable patch grids
    assert shapes.lm_config(shapes.REAL).tie_word_embeddings


def test_an_unknown_preset_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"unknown shapes preset 'huge'; choose one of \['real', 'tiny'\]"):
        shapes.get_shapes("huge")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("real_shapes")
    return out, real_shapes.run(real_shapes.RealShapesConfig(output_dir=out, **TINY))


def _check_policy_rows(rows: list[dict], frozen: bool) -> None:
    tiny_lm = shapes.parameter_counts(shapes.TINY)["lm"]
    vocab, width = shapes.TINY.lm["vocab_size"], shapes.TINY.lm["hidden_size"]
    by_kind = {r["tokenizer"]: r for r in rows}
    assert sorted(by_kind) == ["bin", "fast", "vqvae"]
    expected_rows = {"bin": 256, "vqvae": 7 * 256, "fast": by_kind["fast"]["vocab"]}
    for kind, r in by_kind.items():
        n = expected_rows[kind]
        # Action rows follow all 1,024 embedding rows (the text tokenizer has 512 ids).
        assert r["lm_rows"] == {"start": vocab, "end": vocab + n}, kind
        # The head stays tied to the resized input embedding: one (V + n, H) matrix, not two.
        assert r["params_by_part"]["lm"] == tiny_lm + n * width, kind
        parts = r["params_by_part"]
        frozen_part = parts["action_tokenizer"] + (parts["vision"] if frozen else 0)
        assert r["trainable_params_m"] == pytest.approx(r["params_m"] - frozen_part / 1e6), kind
        assert r["train_step_ms"] > 0 and r["latency_ms"] > 0 and r["memory_mb"] > 0
    assert by_kind["bin"]["lm_steps_per_chunk"] == 56 and by_kind["vqvae"]["lm_steps_per_chunk"] == 7
    assert 1 <= by_kind["fast"]["lm_steps_per_chunk"] <= 56


def test_real_shapes_runs_every_stage_at_the_tiny_preset(tiny_run):
    out, result = tiny_run
    _check_policy_rows(result["policy"], frozen=True)
    salt = result["salt"]
    assert salt["salt"]["lm_tokens_per_step"] > 0
    assert salt["salt_over_vqvae_time"] == pytest.approx(
        salt["salt"]["seconds_per_step"] / salt["vqvae"]["seconds_per_step"]
    )
    assert salt["config"]["latent_dim"] == shapes.TINY.lm["hidden_size"]
    assert json.loads((out / "real_shapes.json").read_text())["policy"] == result["policy"]
    table = (out / "real_shapes.md").read_text()
    assert "| vqvae | 1792 (1024..2815) |" in table and "SALT (latent 64" in table


def test_gpu_suite_runs_on_a_cpu_at_the_tiny_preset(tiny_run):
    out, _ = tiny_run  # the backbones, dataset and tokenizers are reused
    cfg = gpu_suite.GpuSuiteConfig(
        output_dir=out, stages=["salt", "policy"], warmup_steps=1, train_steps=1, latency_calls=1,
        batch_size=2, **TINY,
    )  # fmt: skip
    result = gpu_suite.run(cfg)
    _check_policy_rows(result["policy"], frozen=False)  # the suite trains the towers, as miniVLA
    assert list(result["stage_wall_s"]) == ["build", "salt", "policy"]
    assert result["simpler"] is None and result["device_name"] == "cpu"
    assert "Stage wall times: build" in (out / "gpu_suite.md").read_text()


def test_gpu_suite_rejects_an_unknown_stage():
    with pytest.raises(
        ValueError, match=r"unknown stages \['sim'\]; choose from \['salt', 'policy', 'simpler'\]"
    ):
        gpu_suite.GpuSuiteConfig(stages=["sim"])


@pytest.mark.sim
def test_gpu_suite_runs_a_simpler_episode_with_the_cpu_renderer(tmp_path):
    cfg = gpu_suite.GpuSuiteConfig(
        output_dir=tmp_path, stages=["simpler"], render_backend="cpu", asset_dir=str(SHARED_ASSETS), **TINY
    )
    sim = gpu_suite.run(cfg)["simpler"]
    assert sim["task"] == "carrot" and sim["episodes"] == 1 and sim["steps"] == 60  # one full episode
    assert sim["steps_per_s"] > 0
