"""Hub model cards of saved action tokenizers, built with ``huggingface_hub.ModelCard`` from a template.

The card's YAML metadata (``ModelCardData``) carries what the Hub indexes: ``license``, ``library_name``,
``tags`` (the family, ``lerobot``, ``action-tokenizer``), ``datasets`` (the training dataset when it is a Hub
repo id), ``base_model`` (SALT's frozen LM when it is a Hub id) and ``pipeline_tag``-free custom fields. The
body states the rate (tokens per chunk, bits per timestep), the held-out L1 and code usage from the run's
``metrics.json`` when there is one, and how to install the plugin and load the tokenizer.

    card = tokenizer_card(tokenizer, metrics=json.load(open("metrics.json")), train_config=cfg_json)
    card.save("README.md")
"""

from __future__ import annotations

from typing import Any

from huggingface_hub import ModelCard, ModelCardData

from lerobot_salt.tokenizers.base import TokenizerConfig, looks_like_local_path

LICENSE = "apache-2.0"
LIBRARY_NAME = "lerobot"
PIP_PACKAGE = "lerobot_policy_salt"

TEMPLATE = """---
{{ card_data }}
---

# {{ title }}

A **{{ family }}** action tokenizer for [LeRobot](https://github.com/huggingface/lerobot), saved by
lerobot-salt (the `{{ pip_package }}` plugin). It maps a normalized chunk of {{ chunk_size }} steps x {{ action_dim }} action
dimensions to {{ rate_tokens }} integer ids in [0, {{ vocab_size }}) and back; the normalization statistics
(q01/q99, binary gripper dims {{ gripper_dims }}) travel with the weights.

| | |
|---|---|
| family | {{ family }}{% if saved_type != family %} (saved as `{{ saved_type }}`){% endif %} |
| tokens per chunk | {{ tokens_per_chunk }} |
| bits per timestep | {{ bits_per_timestep }} |
| vocabulary | {{ vocab_size }} |
{% if dataset %}| training dataset | `{{ dataset }}` |
{% endif %}{% if base_model %}| frozen LM of the alignment loss | `{{ base_model }}` |
{% endif %}{% if heldout_l1 is not none %}| held-out L1 (normalized units, {{ heldout_episodes }} episodes) | {{ heldout_l1 }} |
{% endif %}{% if token_usage is not none %}| code usage (fraction of ids used on held-out chunks) | {{ token_usage }} |
{% endif %}{% if group_usage %}| per-group code usage | {{ group_usage }} |
{% endif %}
{% if has_metrics %}The figures come from `metrics.json` (uploaded beside this card{% if has_curves %}, with
`training_curves.png`{% endif %}{% if has_config %} and the run's `train_config.json`{% endif %}).
{% else %}No training metrics were recorded with this artifact.
{% endif %}
## Install and load

```bash
pip install {{ pip_package }}
```

```python
from lerobot_salt.tokenizers import ActionTokenizer

tok = ActionTokenizer.from_pretrained("{{ load_name }}")  # a Hub repo id or a local directory
ids = tok.encode(tok.normalize(raw_chunks)).ids            # raw_chunks: (B, {{ chunk_size }}, {{ action_dim }}) float
actions = tok.unnormalize(tok.decode(ids).actions)         # back to raw units
```

Train a `salt_minivla` policy on its ids with LeRobot's own trainer (the plugin is discovered automatically):

```bash
lerobot-train --policy.type=salt_minivla --policy.action_tokenizer={{ load_name }} \\
    --dataset.repo_id=<dataset> --output_dir=outputs/policy
```
"""


def _fmt(value: Any, digits: int = 4) -> str | None:
    return None if value is None else f"{float(value):.{digits}f}"


def tokenizer_card(
    tokenizer: Any,
    metrics: dict[str, Any] | None = None,
    train_config: dict[str, Any] | None = None,
    repo_id: str | None = None,
    has_curves: bool = False,
) -> ModelCard:
    """The model card of ``tokenizer`` (an ``ActionTokenizer``).

    Args:
        tokenizer: the fitted / trained tokenizer (its config and rate).
        metrics: the run's ``metrics.json`` (``tokenizer_type``, ``heldout`` with ``l1`` / ``token_usage`` /
            ``usage/g<i>``, ``heldout_episodes``); None: rate figures only.
        train_config: the run's config JSON (``dataset.repo_id``, ``tokenizer.align.lm`` for SALT).
        repo_id: the Hub repo the card is pushed to (used in the load snippet).
        has_curves: whether ``training_curves.png`` is uploaded beside the card.
    """
    c = tokenizer.config
    metrics = metrics or {}
    train_config = train_config or {}
    saved_type = tokenizer.config_dict()["type"]  # SALT saves as vqvae
    family = str(
        metrics.get("tokenizer_type") or (train_config.get("tokenizer") or {}).get("type") or saved_type
    )
    dataset = (train_config.get("dataset") or {}).get("repo_id")
    hub_dataset = (
        dataset
        if dataset and not dataset.startswith("local/") and not looks_like_local_path(dataset)
        else None
    )
    lm = ((train_config.get("tokenizer") or {}).get("align") or {}).get("lm")  # the aligned LM, if any
    base_model = lm if lm and not looks_like_local_path(str(lm)) and "/" in str(lm) else None
    heldout = metrics.get("heldout") or {}
    groups = sorted((k for k in heldout if k.startswith("usage/g")), key=lambda k: int(k.split("/g")[1]))
    tags = ["lerobot", "lerobot-salt", "robotics", "action-tokenizer", family]
    if saved_type != family:
        tags.append(saved_type)
    data = ModelCardData(
        license=LICENSE,
        library_name=LIBRARY_NAME,
        tags=tags,
        datasets=[hub_dataset] if hub_dataset else None,
        base_model=base_model,
        # Custom fields (kept by the Hub in the YAML header): the rate a user compares tokenizers by.
        tokenizer_family=family,
        tokens_per_chunk=round(float(tokenizer.tokens_per_chunk), 4),
        bits_per_timestep=round(float(tokenizer.bits_per_timestep), 4),
        vocab_size=int(tokenizer.vocab_size),
        chunk_size=int(c.chunk_size),
        action_dim=int(c.action_dim),
    )
    return ModelCard.from_template(
        data,
        template_str=TEMPLATE,
        title=f"{_display_name(family)} action tokenizer" + (f" for {dataset}" if dataset else ""),
        family=family,
        saved_type=saved_type,
        chunk_size=c.chunk_size,
        action_dim=c.action_dim,
        gripper_dims=list(c.gripper_dims),
        vocab_size=tokenizer.vocab_size,
        rate_tokens=(
            f"{int(tokenizer.tokens_per_chunk)}"
            if float(tokenizer.tokens_per_chunk).is_integer()
            else f"a variable number of (on average {float(tokenizer.tokens_per_chunk):.2f})"
        ),
        tokens_per_chunk=_fmt(tokenizer.tokens_per_chunk, 2),
        bits_per_timestep=_fmt(tokenizer.bits_per_timestep, 2),
        dataset=dataset,
        base_model=base_model or lm,
        heldout_l1=_fmt(heldout.get("l1")),
        heldout_episodes=metrics.get("heldout_episodes"),
        token_usage=_fmt(heldout.get("token_usage"), 3),
        group_usage=", ".join(f"{heldout[k]:.3f}" for k in groups) if groups else None,
        has_metrics=bool(metrics),
        has_curves=has_curves,
        has_config=bool(train_config),
        pip_package=PIP_PACKAGE,
        load_name=repo_id or "<this repo id or directory>",
    )


PLUGIN_SECTION = """
## Requires the lerobot-salt plugin

This `salt_minivla` policy is not part of LeRobot itself: install the plugin before loading it (LeRobot
0.6.1 then discovers it by itself, no `--policy.discover_packages_path` needed):

```bash
pip install {pip_package}
lerobot-eval --policy.path={policy} --env.type=simpler_widowx --env.task=all --eval.n_episodes=24 --eval.batch_size=1
```

Its frozen **{tokenizer}** action tokenizer is stored inside the checkpoint (`action_tokenizer.*` tensors); the
policy predicts the token ids of each {chunk}-step action chunk and decodes them with it.
"""


def _display_name(family: str) -> str:
    """The family's ``display_name`` (FAST, SALT), else its type name."""
    known = TokenizerConfig.get_known_choices()
    return (known[family].display_name if family in known else None) or family


def add_plugin_info(card: ModelCard, config: Any) -> ModelCard:
    """Extend LeRobot's policy card (``PreTrainedPolicy.generate_model_card``) for a ``salt_minivla`` policy.

    Adds the plugin tags (``lerobot-salt``, ``action-tokenizer``, the tokenizer family), the LM backbone as
    ``base_model`` when it is a Hub id and LeRobot set none, and an install section (``pip install
    lerobot_policy_salt``) at the top of the body.
    """
    tok = config.action_tokenizer_config or {}
    family = str(tok.get("type", "unknown"))
    tags = list(card.data.tags or [])
    for tag in ("lerobot-salt", "action-tokenizer", f"{family}-tokenizer"):
        if tag not in tags:
            tags.append(tag)
    card.data.tags = tags
    lm = str(config.lm_backbone)
    if not getattr(card.data, "base_model", None) and "/" in lm and not looks_like_local_path(lm):
        card.data.base_model = lm
    section = PLUGIN_SECTION.format(
        pip_package=PIP_PACKAGE,
        policy=getattr(config, "repo_id", None) or "<this repo id>",
        tokenizer=family,
        chunk=config.chunk_size,
    )
    text = card.text
    head = text.find("\n## ")  # before LeRobot's first section
    card.text = text[:head] + "\n" + section + text[head:] if head >= 0 else text + section
    return card
