"""The LeRobot processor step: registry, None action, save/load through LeRobot's pipeline, normalized once,
and a pi0fast-style preprocessor on a real LeRobot DataLoader batch."""

import json

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, NormalizationMode, PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.policies.pi0_fast.configuration_pi0_fast import PI0FastConfig
from lerobot.policies.pi0_fast.processor_pi0_fast import Pi0FastPrepareStateAndLanguageTokenizerProcessorStep
from lerobot.processor import (
    ActionTokenizerProcessorStep,
    DataProcessorPipeline,
    NormalizerProcessorStep,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
    RelativeActionsProcessorStep,
    TokenizerProcessorStep,
    create_transition,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import ACTION, ACTION_TOKEN_MASK, ACTION_TOKENS, OBS_LANGUAGE_TOKENS

import lerobot_salt  # noqa: F401  (the plugin import registers the step)
from lerobot_salt.tokenizers.processor import (
    ACTION_NORMALIZATION_MODE,
    SaltActionTokenizerProcessorStep,
    check_normalizer_stats,
    tokenizer_dataset_stats,
)
from tests.tokenizers._data import (
    build_lerobot_dataset,
    fitted_tokenizer,
    raw_fitting_data,
    synthetic_episodes,
)


def raw_batch(n: int = 32) -> torch.Tensor:
    """Held-out raw chunks, stretched so some values fall outside the tokenizer's q01..q99 range."""
    x = torch.from_numpy(raw_fitting_data(seed=1)[1][:n]).clone()
    x[..., :6] *= 1.5
    return x


def action_pipeline(tok) -> DataProcessorPipeline:
    normalizer = NormalizerProcessorStep(
        features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        norm_map={FeatureType.ACTION: ACTION_NORMALIZATION_MODE},
        stats=tokenizer_dataset_stats(tok),
    )
    return DataProcessorPipeline(
        steps=[normalizer, SaltActionTokenizerProcessorStep(tokenizer=tok)], name="salt_test"
    )


def padded(ids: torch.Tensor, mask: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    pad = width - ids.shape[1]
    return torch.nn.functional.pad(ids, (0, pad)), torch.nn.functional.pad(mask, (0, pad))


def test_the_plugin_import_registers_the_step():
    assert ProcessorStepRegistry.get("salt_action_tokenizer") is SaltActionTokenizerProcessorStep


def test_a_missing_action_passes_through_untouched():
    step = SaltActionTokenizerProcessorStep(tokenizer=fitted_tokenizer("bin"))
    obs = {"observation.state": torch.zeros(1, 8)}
    out = step(
        create_transition(observation=obs, action=None, complementary_data={"task": ["open the drawer"]})
    )
    assert out[TransitionKey.ACTION] is None
    assert out[TransitionKey.OBSERVATION] is obs
    assert out[TransitionKey.COMPLEMENTARY_DATA] == {"task": ["open the drawer"]}


@pytest.mark.parametrize("name", ["bin", "fast"])
def test_pipeline_tokens_equal_direct_encode_of_the_tokenizers_normalization(name):
    """Normalized exactly once: LeRobot's normalizer (tokenizer stats) -> step == tok.encode(tok.normalize(raw))."""
    tok = fitted_tokenizer(name)
    raw = raw_batch()
    pipe = action_pipeline(tok)
    assert (
        pipe.steps[0](create_transition(action=raw))[TransitionKey.ACTION].abs() > 1
    ).any()  # clip matters
    out = pipe({ACTION: raw})
    direct = tok.encode(tok.normalize(raw))
    width = out[ACTION_TOKENS].shape[1]
    assert width == max(tok.max_tokens_per_chunk, direct.ids.shape[1])
    ids, mask = padded(direct.ids, direct.mask, width)
    assert torch.equal(out[ACTION_TOKENS], ids) and torch.equal(out[ACTION_TOKEN_MASK], mask)
    assert out[ACTION_TOKENS].dtype == torch.long and out[ACTION_TOKEN_MASK].dtype == torch.bool
    # Negative control: normalizing twice gives other tokens, so the equality above can fail. (A twice-normalized
    # gripper, -1 / +1, is refused as off-convention; put it back to raw {0, 1} to normalize the motion twice.)
    once = tok.normalize(raw)
    with pytest.raises(ValueError, match="gripper dim 6 = -1 .* outside the declared gripper range"):
        tok.normalize(once)
    once[..., 6] = (once[..., 6] + 1) / 2
    twice = tok.encode(tok.normalize(once))
    assert not torch.equal(padded(twice.ids, twice.mask, width)[0], out[ACTION_TOKENS])
    check_normalizer_stats(tok, pipe.steps[0].stats)


@pytest.mark.parametrize("name", ["bin", "fast"])
def test_pipeline_round_trips_bit_identically_through_save_and_from_pretrained(name, tmp_path):
    tok = fitted_tokenizer(name)
    pipe = action_pipeline(tok)
    pipe.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "salt_test.json").read_text())
    entry = saved["steps"][1]
    assert entry["registry_name"] == "salt_action_tokenizer"
    assert entry["config"]["tokenizer_config"]["type"] == name
    assert (
        tmp_path / entry["state_file"]
    ).is_file()  # self-contained: the tokenizer state is in the pipeline
    loaded = DataProcessorPipeline.from_pretrained(tmp_path, config_filename="salt_test.json")
    step, loaded_step = pipe.steps[1], loaded.steps[1]
    assert isinstance(loaded_step, SaltActionTokenizerProcessorStep)
    assert loaded_step.tokenizer.config == tok.config
    for k, v in step.state_dict().items():
        assert torch.equal(loaded_step.state_dict()[k], v), k
    raw = raw_batch()
    a, b = pipe({ACTION: raw}), loaded({ACTION: raw})
    assert torch.equal(a[ACTION_TOKENS], b[ACTION_TOKENS]) and torch.equal(
        a[ACTION_TOKEN_MASK], b[ACTION_TOKEN_MASK]
    )
    da = step.tokenizer.decode(a[ACTION_TOKENS], a[ACTION_TOKEN_MASK])
    db = loaded_step.tokenizer.decode(b[ACTION_TOKENS], b[ACTION_TOKEN_MASK])
    assert torch.equal(da.actions, db.actions) and bool(db.valid.all())
    features = {PipelineFeatureType.ACTION: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,))}}
    assert loaded_step.transform_features(features) == features


def test_a_tokenizer_override_at_load_is_kept(tmp_path):
    """Like LeRobot's normalizer with override stats: a tokenizer passed at load is not replaced by the saved one."""
    from lerobot_salt.tokenizers import BinConfig, BinTokenizer

    action_pipeline(fitted_tokenizer("bin")).save_pretrained(tmp_path)
    other = BinTokenizer(BinConfig(n_bins=16))
    loaded = DataProcessorPipeline.from_pretrained(
        tmp_path, config_filename="salt_test.json", overrides={"salt_action_tokenizer": {"tokenizer": other}}
    )
    assert loaded.steps[1].tokenizer is other
    assert int(loaded({ACTION: raw_batch()})[ACTION_TOKENS].max()) < 16


def test_single_chunk_and_a_fixed_width():
    tok = fitted_tokenizer("fast")
    step = SaltActionTokenizerProcessorStep(tokenizer=tok, max_action_tokens=40)
    x = tok.normalize(raw_batch(3))
    ids, mask = step.tokenize(x[0])  # (T, D) -> (W,)
    assert ids.shape == (40,) and torch.equal(ids[mask], tok.encode(x[:1]).ids[0][tok.encode(x[:1]).mask[0]])
    narrow = SaltActionTokenizerProcessorStep(tokenizer=tok, max_action_tokens=2)
    ids, mask = narrow.tokenize(x)
    assert ids.shape[1] == tok.encode(x).ids.shape[1]  # widened, never truncated
    assert bool(tok.decode(ids, mask).valid.all())


def test_stats_check_catches_a_normalizer_fed_with_dataset_stats():
    tok = fitted_tokenizer("bin")
    other = {ACTION: {"q01": np.zeros(7, np.float32), "q99": np.ones(7, np.float32)}}
    with pytest.raises(ValueError, match="differs from the tokenizer's"):
        check_normalizer_stats(tok, other)
    with pytest.raises(ValueError, match="no q01/q99 stats"):
        check_normalizer_stats(tok, {ACTION: {"mean": np.zeros(7)}})


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return build_lerobot_dataset(tmp_path_factory.mktemp("salt_tok_ds") / "ds", synthetic_episodes(4, 20))


def test_step_replaces_fast_in_a_pi0fast_style_preprocessor_on_a_dataloader_batch(
    dataset, tiny_lm_dir, tmp_path
):
    """lerobot's pi0_fast preprocessor with our step in place of ActionTokenizerProcessorStep (Hub-free)."""
    from transformers import AutoTokenizer

    tok = fitted_tokenizer("fast")
    cfg = PI0FastConfig(
        device="cpu",
        push_to_hub=False,
        chunk_size=8,
        n_action_steps=8,
        max_state_dim=8,
        input_features={
            "observation.images.image_0": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 16, 16)),
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        normalization_mapping={
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": ACTION_NORMALIZATION_MODE,
        },
    )
    steps = make_default_policy_processor_steps(cfg, tokenizer_dataset_stats(tok, dataset.meta.stats))
    text_tokenizer = AutoTokenizer.from_pretrained(tiny_lm_dir)
    input_steps = [
        steps.rename_observations,
        steps.add_batch_dim,
        RelativeActionsProcessorStep(enabled=cfg.use_relative_actions),
        steps.normalize,
        Pi0FastPrepareStateAndLanguageTokenizerProcessorStep(max_state_dim=cfg.max_state_dim),
        TokenizerProcessorStep(
            tokenizer=text_tokenizer, max_length=48, padding_side="right", padding="max_length"
        ),
        SaltActionTokenizerProcessorStep(tokenizer=tok),  # in place of ActionTokenizerProcessorStep
        steps.to_device,
    ]
    pre, post = make_policy_processor_pipelines(
        input_steps=input_steps, output_steps=[steps.unnormalize, steps.to_cpu]
    )
    assert not any(isinstance(s, ActionTokenizerProcessorStep) for s in pre.steps)
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=16, shuffle=True, generator=torch.Generator().manual_seed(0), num_workers=0
    )
    batch = next(iter(loader))
    raw = batch[ACTION].clone()
    assert raw.shape == (16, 8, 7)
    out = pre(batch)
    direct = tok.encode(tok.normalize(raw))
    ids, mask = padded(direct.ids, direct.mask, out[ACTION_TOKENS].shape[1])
    assert torch.equal(out[ACTION_TOKENS], ids) and torch.equal(out[ACTION_TOKEN_MASK], mask)
    assert out[OBS_LANGUAGE_TOKENS].shape == (16, 48)
    assert out["task"][0].startswith("Task: ")  # the pi0fast state/language step ran before ours
    # Policies decode ids, then LeRobot's unnormalizer (fed the tokenizer's stats) returns raw units.
    decoded = tok.decode(out[ACTION_TOKENS], out[ACTION_TOKEN_MASK])
    assert bool(decoded.valid.all())
    first = post(decoded.actions[:, 0])  # (B, D), what the action queue pops
    torch.testing.assert_close(first, tok.unnormalize(decoded.actions[:, 0]), rtol=1e-5, atol=1e-6)
    # The whole preprocessor reloads through LeRobot; the text tokenizer object is supplied as an override.
    pre.save_pretrained(tmp_path)
    reloaded = PolicyProcessorPipeline.from_pretrained(
        tmp_path,
        config_filename=f"{pre.name}.json",
        overrides={"tokenizer_processor": {"tokenizer": text_tokenizer}},
    )
    again = reloaded(
        next(
            iter(
                torch.utils.data.DataLoader(
                    dataset,
                    batch_size=16,
                    shuffle=True,
                    generator=torch.Generator().manual_seed(0),
                    num_workers=0,
                )
            )
        )
    )
    assert torch.equal(again[ACTION_TOKENS], out[ACTION_TOKENS])
    assert torch.equal(again[OBS_LANGUAGE_TOKENS], out[OBS_LANGUAGE_TOKENS])


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (
            float("nan"),
            r"non-finite value nan in batch row \d+, step \d+, dim 6 \(episode 1, dataset index 27\)",
        ),
        (
            -1.0,
            r"gripper dim 6 = -1 \(raw; -3 normalized\) in batch row \d+, step \d+ \(episode 1, dataset index 27\)",
        ),
    ],
)
def test_a_dataloader_batch_with_a_bad_action_names_episode_and_frame(value, match, tmp_path):
    """What lerobot-train runs: dataset -> DataLoader -> LeRobot's normalizer -> our step. Before, a NaN gripper
    became "closed" (-1) and a -1 gripper "closed" too, and training went on."""
    episodes = synthetic_episodes(3, 20)
    episodes[1][7, 6] = value  # episode 1, frame 7 = dataset index 20 + 7
    ds = build_lerobot_dataset(tmp_path / "ds", episodes, repo_id="local/salt_bad_action")
    tok = fitted_tokenizer("bin")
    pipe = action_pipeline(tok)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=len(ds), shuffle=False)))
    with pytest.raises(ValueError, match=match):
        pipe(batch)
    batch[ACTION][batch["episode_index"] == 1] = 0.0  # the same batch without the bad frame goes through
    batch[ACTION][..., 6] = 1.0
    assert pipe(batch)[ACTION_TOKENS].shape == (len(ds), 56)
