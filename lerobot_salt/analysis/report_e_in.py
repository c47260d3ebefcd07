"""The E_in probe (report section 5; the SALT paper's Table 3 E_in column): a policy's action-token embeddings.

``salt_minivla`` feeds the LM action token ``k`` at chunk position ``j`` as the input-embedding row of LM id
``lm_id(j, k)`` (:mod:`lerobot_salt.policies.salt_minivla.action_vocab`: one block of rows per residual group
for VQ-VAE / SALT, one shared block for Bin / FAST). Per labelled episode, its chunks are encoded with the
policy's own frozen tokenizer exactly as the token-id probe encodes them
(:func:`~lerobot_salt.analysis.probes.token_inputs`), every id is replaced by its row ``E_in[lm_id(j, k)]``,
and the sequence of those vectors is probed for the verb by the same Transformer probe (continuous mode: a
linear input layer instead of a learned id embedding; the same chunk-slot and position embeddings), on the
same folds. Beside it, the token-id probe of the same tokenizer on the same episodes.

The rows are centred, projected onto their first ``components`` principal components (the probe's input holds
one vector per token: E x S x H_lm floats would be gigabytes for an LM of width 896; the kept share of their
variance is reported; ``components=0`` keeps all H_lm dimensions) and scaled by one factor to unit RMS.

Axis letters: E episodes, S sequence positions, H LM width, P principal components, G blocks, K ids per block.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from lerobot_salt.analysis.probes import ProbeInputs, ProbeResult, token_inputs
from lerobot_salt.analysis.report import ProbeJob, ReportData, ReportOptions, SectionSkippedError


def check_policy(source: str, action_dim: int) -> None:
    """``source`` must be a saved ``salt_minivla`` policy whose tokenizer reads ``action_dim``-D actions.

    Reads only its ``config.json`` (no weights), so a wrong ``--policy`` fails before any section runs.
    """
    path = Path(source)
    config = path / "config.json"
    if not config.is_file() or not (path / "model.safetensors").is_file():
        hint = " (its pretrained_model/ subdirectory?)" if (path / "pretrained_model").is_dir() else ""
        raise FileNotFoundError(
            f"--policy={source}: no config.json + model.safetensors there{hint}; pass the pretrained_model "
            "directory of a salt_minivla checkpoint (e.g. outputs/train/<run>/checkpoints/last/pretrained_model)"
        )
    raw = json.loads(config.read_text())
    if raw.get("type") != "salt_minivla":
        raise ValueError(f"--policy={source}: a {raw.get('type')!r} policy, not salt_minivla")
    tok = raw.get("action_tokenizer_config") or {}
    if tok.get("action_dim") != action_dim:
        raise ValueError(
            f"--policy={source}: its action tokenizer ({tok.get('type')}) has action_dim={tok.get('action_dim')} "
            f"but the dataset's actions have dimension {action_dim}; pass a policy trained on this dataset's actions"
        )


def load_policy(source: str):
    """The saved policy (:meth:`SaltMinivlaPolicy.from_pretrained`), in eval mode on the CPU."""
    from lerobot.configs import PreTrainedConfig

    from lerobot_salt.policies.salt_minivla import SaltMinivlaPolicy

    config = PreTrainedConfig.from_pretrained(source)
    config.device = "cpu"
    return SaltMinivlaPolicy.from_pretrained(source, config=config).eval()


def project_rows(rows: torch.Tensor, components: int) -> tuple[torch.Tensor, float]:
    """Rows (G, K, H) -> centred, on their first ``components`` principal axes (G, K, P), scaled to unit RMS.

    ``components=0`` keeps all H dimensions (only centred and scaled). The one scale factor for all rows (an LM's
    embedding rows are ~0.02 in size, too small for the probe's optimizer) keeps every ratio of distances.

    Returns:
        The rows and the share of their variance the kept components hold (1.0 for ``components=0``).
    """
    flat = rows.reshape(-1, rows.shape[-1]).double()  # (G K, H)
    coords = flat - flat.mean(0)
    kept = 1.0
    if components > 0:
        _, s, vh = torch.linalg.svd(coords, full_matrices=False)
        p = min(components, vh.shape[0])
        total = float((s**2).sum())
        kept = float((s[:p] ** 2).sum()) / total if total > 0 else 1.0
        coords = coords @ vh[:p].T  # (G K, P)
    rms = float(coords.pow(2).mean().sqrt())
    coords = coords / rms if rms > 0 else coords
    return coords.float().reshape(*rows.shape[:-1], coords.shape[-1]), kept


def e_in_inputs(tokens: ProbeInputs, block_of_position: torch.Tensor, rows: torch.Tensor) -> ProbeInputs:
    """The token-id probe's inputs with each id at chunk slot ``j`` replaced by ``rows[block(j), id]``.

    Args:
        tokens: :func:`token_inputs` of the policy's tokenizer (ids, their slot in the chunk, mask).
        block_of_position: (L_max,) the LM block of each chunk position (``ActionVocabulary.block_of_position``).
        rows: (G, K, F) the block rows (raw E_in or :func:`project_rows`).
    """
    block = block_of_position[tokens.slot.clamp(max=len(block_of_position) - 1)]  # (E, S)
    feats = rows[block, tokens.ids.clamp(0, rows.shape[1] - 1)]  # (E, S, F)
    return ProbeInputs(None, feats * tokens.mask[..., None], tokens.slot, tokens.mask)


def e_in_results(data: ReportData, options: ReportOptions) -> dict[str, Any]:
    """The E_in probe and the same tokenizer's token-id probe (once per run: the summary reads it too)."""
    if "e_in" in data.cache:  # the summary's policy row asked first
        return data.cache["e_in"]
    policy = load_policy(options.policy)
    tok, vocab = policy.action_tokenizer, policy.model.action_vocab
    data.cache["e_in_tokenizer"] = tok
    rows, kept = project_rows(policy.action_token_input_embeddings(), options.e_in_components)
    tokens = token_inputs(tok, data.episodes, options.probe.max_chunks)
    inputs = e_in_inputs(tokens, vocab.block_of_position.cpu(), rows)
    out = {
        "policy": options.policy,
        "tokenizer": {"type": tok.config.type, "vocab_size": int(tok.vocab_size),
                      "bits_per_timestep": float(tok.bits_per_timestep)},
        "lm_width": int(policy.model.lm.get_input_embeddings().embedding_dim),
        "blocks": int(vocab.num_blocks), "components": int(rows.shape[-1]), "variance_kept": kept,
    }  # fmt: skip
    # side by side, and once per report (the token-id probe is the summary's when the policy's tokenizer is given)
    e_in, ids = data.probes(
        [ProbeJob(inputs, options.probe, "e_in"), ProbeJob(tokens, options.probe, "tokens")],
        desc="E_in probes",
    )
    out["e_in"], out["token_ids"] = e_in.to_dict(), ids.to_dict()
    data.cache["e_in"] = out
    return out


def section_e_in(data: ReportData, options: ReportOptions, figures: Path) -> dict[str, Any]:
    """E_in probe vs the token-id probe of the policy's tokenizer; a confusion matrix of the E_in probe."""
    from lerobot_salt.analysis.plots import plot_confusion
    from lerobot_salt.analysis.report_sections import _pm

    if options.policy is None:
        raise SectionSkippedError(
            "no --policy given (the pretrained_model directory of a salt_minivla policy)"
        )
    r = data.cached_part("probes", lambda: e_in_results(data, options))
    fig = Path(
        plot_confusion(ProbeResult(**r["e_in"]), figures / "confusion_e_in.png", title="E_in probe")
    ).name
    t = r["tokenizer"]
    proj = (
        f"projected onto their first {r['components']} principal components ({100 * r['variance_kept']:.1f}% of "
        "their variance)"
        if options.e_in_components > 0
        else f"all {r['components']} dimensions"
    )
    md = [
        f"Policy `{r['policy']}`: its {t['type']} tokenizer ({t['vocab_size']} ids, {t['bits_per_timestep']:.2f} "
        f"bits per timestep) feeds the LM (width {r['lm_width']}) {r['blocks']} block(s) of action rows. Each "
        "labelled episode's chunks are encoded with that tokenizer; each id becomes the input-embedding row the "
        f"policy feeds it as (E_in, {proj}), and the sequence is probed for the verb with the "
        f"`{options.probe.preset}` probe, {options.probe.num_folds}-fold StratifiedKFold (seed "
        f"{options.probe.seed}), mean ± SE over folds. The token-id probe of the same tokenizer on the same "
        "episodes is the reference.",
        "",
        "| input | macro-F1 | accuracy | verb MI (bits) |",
        "|---|---|---|---|",
    ]
    for label, key in (
        ("E_in (policy input embeddings)", "e_in"),
        ("token ids (same tokenizer)", "token_ids"),
    ):
        p = r[key]
        md.append(
            f"| {label} | {_pm(p['macro_f1'], p['macro_f1_se'])} | {_pm(p['accuracy'], p['accuracy_se'])} | "
            f"{_pm(p['mutual_information_bits'], p['mutual_information_bits_se'])} |"
        )
    md += [
        "",
        f"H(Y) = {r['e_in']['label_entropy_bits']:.3f} bits.",
        "",
        "![E_in confusion](figures/confusion_e_in.png)",
    ]
    return {"markdown": "\n".join(md), "figures": [fig], **r}
