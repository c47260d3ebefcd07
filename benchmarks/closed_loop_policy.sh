#!/usr/bin/env bash
# The closed-loop recipe of docs/closed_loop.md, end to end on CPU: data -> instruction LM -> tokenizers ->
# a small salt_minivla (lerobot-train) -> lerobot-eval in salt_synthetic -> the ladder table.
#
#   OUT=outputs/closed_loop STEPS=4000 EPISODES_PER_VERB=10 bash benchmarks/closed_loop_policy.sh
#
# The commands are the ones that produced docs/closed_loop.md's figures (2 CPU cores, shared). Defaults: the
# first recipe (distractors, q01/q99 bounds, 1,500 tokenizer steps, the DINOv2 tower, constant lr). The
# second recipe of docs/closed_loop.md ("A second recipe"):
#   DISTRACTORS=false STATS_QUANTILE=0 TOKENIZER_STEPS=3000 TOWER=resnet SCHEDULE=cosine STEPS=3000 \
#       EPISODES_PER_VERB=5 bash benchmarks/closed_loop_policy.sh
# Corrective (DART) demonstrations instead of the scripted ones (docs/closed_loop.md, "Corrective demonstrations"):
#   DART_XYZ=0.003 DART_ROT=0.02 OUT=outputs/closed_loop_dart ... bash benchmarks/closed_loop_policy.sh
set -euo pipefail
OUT=${OUT:-outputs/closed_loop}
STEPS=${STEPS:-4000}
EPISODES_PER_VERB=${EPISODES_PER_VERB:-10}
TOKENIZER=${TOKENIZER:-salt}
DISTRACTORS=${DISTRACTORS:-true}        # false: the same episodes without the distractor objects
STATS_QUANTILE=${STATS_QUANTILE:-0.01}  # tokenizer normalization bounds (0: min/max)
TOKENIZER_STEPS=${TOKENIZER_STEPS:-1500}
TOWER=${TOWER:-dino}                    # dino: build_small_dino_tower; resnet: build_small_resnet_tower
SCHEDULE=${SCHEDULE:-constant}          # constant 1e-3 (the policy preset) or cosine 1e-3 -> 1e-4, warmup 100
KEYPOINTS=${KEYPOINTS:-0}               # --policy.vision_keypoints (0: patch tokens; K: K spatial-softmax keypoints)
AUX=${AUX:-0}                           # --policy.aux_action_weight (0: token cross-entropy only)
SKIP=${SKIP:-false}                     # --policy.action_head_skip
TOWER_DIR=${TOWER_DIR:-}                # a tower directory to use instead of a fresh one (e.g. vision_localization.py --save_tower)
DART_XYZ=${DART_XYZ:-0}                 # corrective demonstrations: --dataset.dart_xyz (m; 0 and DART_ROT 0: the scripted episodes)
DART_ROT=${DART_ROT:-0}                 # --dataset.dart_rot (rad)
DART_SUCCESS_ONLY=${DART_SUCCESS_ONLY:-false}  # --dataset.dart_success_only (needs DART_XYZ or DART_ROT > 0)
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} LEROBOT_SALT_FAST_QUERY=${LEROBOT_SALT_FAST_QUERY:-1}
BIN=$(dirname "$(command -v python)")

# 1. 2,000 synthetic episodes at 64 px, the demo's instruction LM, Bin / FAST / VQ-VAE / SALT (1,500 steps).
# The tokenizer recipe these figures were measured with (the demo's defaults before it moved to the benchmark's
# recipe on its own 8 px dataset): trained on this dataset's 90% split, encoder [256, 256], 20 warmup steps.
"$BIN/lerobot-salt-demo" --output_dir="$OUT/base" --dataset.image_size=64 --dataset.num_episodes=2000 \
    --dataset.distractors="$DISTRACTORS" --dataset.dart_xyz="$DART_XYZ" --dataset.dart_rot="$DART_ROT" \
    --dataset.dart_success_only="$DART_SUCCESS_ONLY" --tokenizers.steps="$TOKENIZER_STEPS" \
    --tokenizers.dataset=dataset --tokenizers.val_fraction=0.1 --tokenizers.encoder_hidden='[256,256]' \
    --tokenizers.warmup_steps=20 \
    --tokenizers.stats_quantile="$STATS_QUANTILE" --stages='[dataset,instruction_lm,tokenizers]'

# 2. One small 64 px tower, random weights: DINOv2 (8 x 8 patches of 8 px) or ResNet (8 x 8 cells at stride 8).
if [ -n "$TOWER_DIR" ]; then
    rm -rf "$OUT/tower64" && cp -r "$TOWER_DIR" "$OUT/tower64"
else
    python -c "from pathlib import Path; from lerobot_salt.policies.salt_minivla import backbones; \
getattr(backbones, 'build_small_${TOWER}_tower')(Path('$OUT/tower64'))"
fi
SCHED_ARGS=()
if [ "$SCHEDULE" = cosine ]; then
    SCHED_ARGS=(--use_policy_training_preset=false --optimizer.type=adamw --optimizer.lr=1e-3
        --optimizer.weight_decay=0.0 --optimizer.grad_clip_norm=1.0 --scheduler.type=cosine_decay_with_warmup
        --scheduler.num_warmup_steps=100 --scheduler.num_decay_steps="$STEPS" --scheduler.peak_lr=1e-3
        --scheduler.decay_lr=1e-4)
fi

# 3. The policy on the first 1,800 episodes (1,800-1,999 stay held out), the state as one extra token.
EPISODES=$(python -c "print(','.join(map(str, range(1800))))")
"$BIN/lerobot-train" --policy.type=salt_minivla --policy.action_tokenizer="$OUT/base/tokenizers/$TOKENIZER/tokenizer" \
    --policy.vision_backbones="[$OUT/tower64]" --policy.lm_backbone="$OUT/base/backbones/lm" \
    "--policy.prompt_template=In {instruction} Out" --policy.use_state=true --policy.optimizer_lr=1e-3 \
    --policy.vision_keypoints="$KEYPOINTS" --policy.aux_action_weight="$AUX" --policy.action_head_skip="$SKIP" \
    --policy.push_to_hub=false --policy.device=cpu --policy.dtype=float32 \
    --dataset.repo_id=local/synthetic_bridge --dataset.root="$OUT/base/dataset" --dataset.episodes="[$EPISODES]" \
    --steps="$STEPS" --batch_size=32 --num_workers=1 --save_freq=1000 --log_freq=50 --seed=0 \
    --wandb.enable=false --output_dir="$OUT/policy_$TOKENIZER" "${SCHED_ARGS[@]}"

# 3b. Held-out frames (512 of episodes 1,800-1,999): action L1 against predict-the-mean, token accuracy.
python -c "import json, sys; from lerobot_salt.policies.salt_minivla.evaluation import evaluate_checkpoint_on_dataset as e; \
r = e(sys.argv[1], 'local/synthetic_bridge', sys.argv[2], range(1800, 2000), batch_size=32, max_frames=512, image_swap=True); \
print(json.dumps({k: r[k] for k in ('token_accuracy', 'action_l1', 'baseline_l1', 'image_reliance', 'frames')}))" \
    "$OUT/policy_$TOKENIZER/checkpoints/last/pretrained_model" "$OUT/base/dataset"

# 4. Closed loop: every verb, EPISODES_PER_VERB evaluation episodes each (EVAL_SEED, never trained on).
"$BIN/lerobot-eval" --policy.path="$OUT/policy_$TOKENIZER/checkpoints/last/pretrained_model" \
    --env.type=salt_synthetic --env.image_size=64 --env.distractors="$DISTRACTORS" \
    --eval.n_episodes="$EPISODES_PER_VERB" --eval.batch_size=1 \
    --policy.device=cpu --output_dir="$OUT/eval_$TOKENIZER"
"$BIN/lerobot-salt-closed-loop-report" --eval_dir="$OUT/eval_$TOKENIZER"

# 5. The ladder: expert, normalization clipping, each tokenizer's round trip, and the trained policy.
T="$OUT/base/tokenizers"
python benchmarks/closed_loop.py --out="$OUT/ladder" --episodes_per_verb=20 \
    "--tokenizers={salt: $T/salt/tokenizer, vqvae: $T/vqvae/tokenizer, fast: $T/fast/tokenizer, bin: $T/bin/tokenizer}" \
    "--policies={$TOKENIZER: $OUT/eval_$TOKENIZER/episodes.jsonl}"
