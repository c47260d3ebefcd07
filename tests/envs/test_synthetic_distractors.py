"""``--distractors=false``: the same episodes without the distractor objects, in the dataset and in the env."""

import numpy as np

from lerobot_salt.data.synthetic import (
    ACTION_KEY,
    IMAGE_KEY,
    SyntheticConfig,
    episode_rng,
    generate_episode,
    plan_episode,
)
from lerobot_salt.envs.synthetic.env import SaltSyntheticEnvConfig, SyntheticEnv


def test_without_distractors_every_draw_but_the_clutter_is_the_same():
    for i, verb in enumerate(["put", "push", "open", "fold"]):
        full = plan_episode(episode_rng(4, i), verb)
        bare = plan_episode(episode_rng(4, i), verb, SyntheticConfig(distractors=False))
        assert len(full["scene"]["distractors"]) >= 1 and bare["scene"]["distractors"] == []
        np.testing.assert_array_equal(full[ACTION_KEY], bare[ACTION_KEY])
        np.testing.assert_array_equal(full["start"], bare["start"])
        assert full["task"] == bare["task"]
        np.testing.assert_array_equal(full["scene"]["o"], bare["scene"]["o"])


def test_env_without_distractors_shows_the_dataset_episode_without_distractors():
    cfg = SyntheticConfig(image_size=32, distractors=False)
    for i, verb in enumerate(["put", "pick up", "sweep"]):
        episode = generate_episode(episode_rng(9, i), verb, cfg)
        env = SyntheticEnv(verb, eval_seed=9, image_size=32, render_size=32, distractors=False)
        obs, _ = env.reset(options={"episode_id": i})
        np.testing.assert_array_equal(obs["pixels"]["image_0"], episode[IMAGE_KEY][0])
        with_clutter = generate_episode(episode_rng(9, i), verb, SyntheticConfig(image_size=32))
        assert not np.array_equal(with_clutter[IMAGE_KEY][0], episode[IMAGE_KEY][0])
    assert SaltSyntheticEnvConfig(distractors=False).gym_kwargs["distractors"] is False
    assert SaltSyntheticEnvConfig().gym_kwargs["distractors"] is True
