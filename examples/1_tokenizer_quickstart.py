"""Quickstart: train an action tokenizer on a LeRobotDataset, save it, encode / decode a chunk, probe it.

What this example shows:
  1. load a LeRobotDataset with 8-step action chunks (``delta_timestamps``), as a policy sees them;
  2. train a residual VQ-VAE (or fit FAST) on its episodes and save it as a Hub-style artifact
     (``tokenizer/``: config + safetensors + model card; ``metrics.json``), with the same code as
     ``lerobot-salt-train-tokenizer``;
  3. reload it with ``ActionTokenizer.from_pretrained`` and round-trip one chunk: raw -> normalized -> ids
     -> decoded -> raw;
  4. probe it: how much of the instruction's verb do the token ids carry (macro-F1, mutual information)?
     Needs verb labels (``meta/verb_labels.json``: written by ``lerobot-salt-make-dataset``, or
     ``lerobot-salt-label-verbs`` for your own data).

Run it on a synthetic dataset (``lerobot-salt-make-dataset --output_dir=outputs/synthetic_bridge``)::

    python examples/1_tokenizer_quickstart.py --dataset_root=outputs/synthetic_bridge \\
        --output_dir=outputs/examples/quickstart

Defaults are small (minutes on a CPU); raise ``--steps`` and the model sizes for a real tokenizer
(``configs/tokenizer/vqvae.json`` holds the recipe of the README's table).
"""

import argparse
import json
from pathlib import Path

from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_salt.analysis.probes import ProbeConfig, load_labeled_episodes, probe_tokenizer
from lerobot_salt.tokenizers import ActionTokenizer
from lerobot_salt.tokenizers.fast import FastConfig
from lerobot_salt.tokenizers.training import TokenizerDatasetConfig, TrainTokenizerConfig, run
from lerobot_salt.tokenizers.vqvae import VQVAEConfig


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset_repo_id", default="local/synthetic_bridge")
    p.add_argument(
        "--dataset_root", required=True, help="local LeRobotDataset directory (holds meta/info.json)"
    )
    p.add_argument("--output_dir", required=True)
    p.add_argument("--tokenizer", choices=["vqvae", "fast"], default="vqvae")
    p.add_argument("--steps", type=int, default=300, help="VQ-VAE optimizer steps (FAST is fitted, no steps)")
    p.add_argument("--latent_dim", type=int, default=64)
    p.add_argument("--codebook_size", type=int, default=256)
    p.add_argument("--probe_epochs", type=int, default=12, help="0 skips the probe")
    p.add_argument("--probe_folds", type=int, default=5)
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    out = Path(args.output_dir)

    # 1. The dataset, with the policy's view of the action: a chunk of the next 8 steps per frame.
    meta_ds = LeRobotDataset(args.dataset_repo_id, root=args.dataset_root)
    fps, chunk = meta_ds.fps, 8
    dataset = LeRobotDataset(
        args.dataset_repo_id,
        root=args.dataset_root,
        delta_timestamps={"action": [i / fps for i in range(chunk)]},
    )
    print(f"dataset: {dataset.num_episodes} episodes, {dataset.num_frames} frames at {fps} fps")

    # 2. Train (VQ-VAE) or fit (FAST). `run` is what `lerobot-salt-train-tokenizer` calls: it splits the
    #    episodes 90/10 by episode, computes the q01/q99 statistics on the train side, trains, scores the
    #    held-out side and writes output_dir/{tokenizer/, metrics.json}.
    if args.tokenizer == "vqvae":
        tok_cfg = VQVAEConfig(
            chunk_size=chunk,
            latent_dim=args.latent_dim,
            codebook_size=args.codebook_size,
            encoder_hidden=[128],
        )
    else:
        tok_cfg = FastConfig(chunk_size=chunk, vocab_size=256, target_tokens_per_chunk=7.0)
    cfg = TrainTokenizerConfig(
        dataset=TokenizerDatasetConfig(repo_id=args.dataset_repo_id, root=args.dataset_root),
        tokenizer=tok_cfg,
        output_dir=out,
        steps=args.steps,
        batch_size=16,
        warmup_steps=min(100, args.steps // 10),
        lr_decay_steps=args.steps,
        eval_freq=0,
        save_freq=0,
        log_freq=max(1, args.steps // 5),
        overwrite=True,  # rerunning the example replaces its own artifact (never checkpoints)
    )
    metrics = run(cfg)
    print(
        f"{args.tokenizer}: {metrics['tokens_per_chunk']:.2f} tokens/chunk, {metrics['bits_per_timestep']:.2f} "
        f"bits/timestep, held-out L1 {metrics['heldout']['l1']:.4f} (normalized units)"
    )

    # 3. Load the artifact back (a directory or a Hub repo id) and round-trip one chunk.
    tok = ActionTokenizer.from_pretrained(out / "tokenizer")
    sample = dataset[0]
    raw = sample["action"][None]  # (1, 8, 7) raw units; sample["action_is_pad"] marks steps past the end
    enc = tok.encode(tok.normalize(raw))  # ids (1, L) in [0, vocab_size), mask (1, L)
    dec = tok.decode(enc.ids, enc.mask)  # normalized (1, 8, 7) + a validity flag per chunk
    recon = tok.unnormalize(dec.actions)
    real = ~sample["action_is_pad"]
    err = (recon[0, real] - raw[0, real]).abs().mean().item()
    print(
        f"chunk 0 -> ids {enc.ids[0][enc.mask[0]].tolist()} -> valid {bool(dec.valid[0])}, raw L1 {err:.5f}"
    )

    # 4. The verb probe on the token ids (5-fold cross-validated; small "fast" preset).
    result = None
    if args.probe_epochs > 0:
        if not (Path(args.dataset_root) / "meta" / "verb_labels.json").is_file():
            print("no meta/verb_labels.json: run `lerobot-salt-label-verbs --root=<dataset>` to probe")
        else:
            # Verbs with fewer episodes than folds cannot be cross-validated: they are dropped (logged).
            episodes, labels, classes = load_labeled_episodes(
                args.dataset_repo_id, args.dataset_root, min_class_count=args.probe_folds
            )
            probe_cfg = ProbeConfig(max_epochs=args.probe_epochs, patience=3, num_folds=args.probe_folds)
            result = probe_tokenizer(tok, episodes, labels, classes, probe_cfg)
            print(
                f"probe over {result.n_episodes} episodes, {len(classes)} verbs: macro-F1 "
                f"{100 * result.macro_f1:.1f}%, accuracy {100 * result.accuracy:.1f}%, "
                f"MI {result.mutual_information_bits:.3f} bits"
            )
    summary = {
        "tokenizer_dir": str(out / "tokenizer"),
        "ids": enc.ids[0][enc.mask[0]].tolist(),
        "valid": bool(dec.valid[0]),
        "chunk_raw_l1": err,
        "metrics": {k: metrics[k] for k in ("tokens_per_chunk", "bits_per_timestep")}
        | {"heldout": metrics["heldout"]},
        "probe": None if result is None else result.to_dict(),
    }
    (out / "quickstart.json").write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
