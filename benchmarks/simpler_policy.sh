#!/usr/bin/env bash
# A salt_minivla trained on CPU in the real simulator port (issue 17, part 2), end to end:
# scripted demonstrations -> instruction LM -> tokenizer -> a small salt_minivla (lerobot-train) ->
# lerobot-eval --env.type=simpler_widowx on the 24 official episodes of each task -> per-task report.
#
#   OUT=outputs/simpler_policy TASKS=stack,carrot EPISODES=80 STEPS=8000 bash benchmarks/simpler_policy.sh
#
# Demonstrations come from perturbed starts (never one of the 24 evaluation configurations) with DART-style
# action noise (the clean action is recorded); one collector process per task, in parallel. The policy recipe
# is docs/closed_loop.md's best one from scratch: a fresh ResNet tower with 32 spatial-softmax keypoints, the
# state token, the auxiliary chunk regression and the action-head skip, cosine lr 1e-3 -> 1e-4, batch 32.
# Every stage is skipped when its output exists (a rerun resumes; delete a stage's folder to redo it).
set -euo pipefail
OUT=${OUT:-outputs/simpler_policy}
TASKS=${TASKS:-stack,carrot}
EPISODES=${EPISODES:-80}                 # kept (successful) demonstrations per task
OBS=${OBS:-128}                          # env / dataset image side (px); the tower resizes to TOWER_SIZE
TOWER_SIZE=${TOWER_SIZE:-64}
TOKENIZER=${TOKENIZER:-salt}             # salt or vqvae (the same recipe; salt adds the alignment loss)
TOKENIZER_STEPS=${TOKENIZER_STEPS:-3000}
STEPS=${STEPS:-8000}
N_ACTION_STEPS=${N_ACTION_STEPS:-8}      # 8: the paper's open-loop chunks; 1: miniVLA's re-query every step
EVAL_EPISODES=${EVAL_EPISODES:-24}
CKPT=${CKPT:-}                           # evaluate this checkpoint (e.g. 006000) instead of training to STEPS
ASSETS=${ASSETS:-../shared/assets/maniskill}
SEED=${SEED:-0}
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} LEROBOT_SALT_FAST_QUERY=${LEROBOT_SALT_FAST_QUERY:-1}
BIN=$(dirname "$(command -v python)")
mkdir -p "$OUT"

# 1. Demonstrations: one collector per task, in parallel; then one merged LeRobotDataset.
IFS=, read -ra TASK_LIST <<< "$TASKS"
if [ ! -f "$OUT/demos/meta/info.json" ]; then
    pids=()
    for i in "${!TASK_LIST[@]}"; do
        t=${TASK_LIST[$i]}
        [ -f "$OUT/demos_$t/meta/info.json" ] && continue
        "$BIN/lerobot-salt-collect-simpler" --env.task="$t" --num_episodes="$EPISODES" \
            --output_dir="$OUT/demos_$t" --env.asset_dir="$ASSETS" --env.observation_height="$OBS" \
            --env.observation_width="$OBS" --noise_xyz=0.003 --noise_rot=0.02 --seed="$i" \
            > "$OUT/collect_$t.log" 2>&1 &
        pids+=($!)
    done
    for p in "${pids[@]}"; do wait "$p"; done  # (set -e: a failed collector stops the script here)
    python - "$OUT" "${TASK_LIST[@]}" <<'EOF'
import sys
from pathlib import Path

from lerobot.datasets.dataset_tools import merge_datasets
from lerobot.datasets.lerobot_dataset import LeRobotDataset

out, tasks = Path(sys.argv[1]), sys.argv[2:]
parts = [LeRobotDataset(f"local/simpler_{t}", root=out / f"demos_{t}") for t in tasks]
merged = merge_datasets(parts, "local/simpler_demos", output_dir=out / "demos")
print(f"merged {[p.num_episodes for p in parts]} episodes -> {merged.num_episodes} ({merged.num_frames} frames)")
EOF
fi
DEMOS="$OUT/demos"

# 2. The instruction LM (SALT's frozen aligner and the policy's LM backbone), on the demos' instructions.
[ -f "$OUT/lm/config.json" ] || "$BIN/lerobot-salt-build-lm" --root="$DEMOS" --output_dir="$OUT/lm" --lm.steps=300

# 3. The tokenizer (min/max bounds: rare large rotations are not clipped), 10% of the episodes held out.
ALIGN=()
[ "$TOKENIZER" = salt ] && ALIGN=(--tokenizer.align.lm="$OUT/lm" --tokenizer.align.weight=0.1)
[ -f "$OUT/tok_$TOKENIZER/tokenizer/tokenizer_config.json" ] || "$BIN/lerobot-salt-train-tokenizer" \
    --tokenizer.type="$TOKENIZER" --dataset.repo_id=local/simpler_demos --dataset.root="$DEMOS" \
    --dataset.val_fraction=0.1 --tokenizer.stats_quantile=0 --tokenizer.latent_dim=64 \
    --tokenizer.encoder_hidden='[256,256]' "${ALIGN[@]}" --steps="$TOKENIZER_STEPS" --warmup_steps=20 \
    --seed="$SEED" --output_dir="$OUT/tok_$TOKENIZER"

# 4. A fresh small ResNet tower, random weights.
[ -d "$OUT/tower" ] || python -c "from pathlib import Path; from lerobot_salt.policies.salt_minivla import backbones; \
backbones.build_small_resnet_tower(Path('$OUT/tower'), image_size=$TOWER_SIZE)"

# 5. The policy on every demonstration (the evaluation starts are the held-out set).
RUN="$OUT/policy_${TOKENIZER}_s$SEED"
CKPT=${CKPT:-$(printf %06d "$STEPS")}
[ -d "$RUN/checkpoints/$CKPT/pretrained_model" ] || "$BIN/lerobot-train" --policy.type=salt_minivla --policy.action_tokenizer="$OUT/tok_$TOKENIZER/tokenizer" \
    --policy.vision_backbones="[$OUT/tower]" --policy.lm_backbone="$OUT/lm" \
    "--policy.prompt_template=In {instruction} Out" --policy.use_state=true --policy.vision_keypoints=32 \
    --policy.aux_action_weight=1 --policy.action_head_skip=true --policy.n_action_steps="$N_ACTION_STEPS" \
    --policy.push_to_hub=false --policy.device=cpu --policy.dtype=float32 \
    --dataset.repo_id=local/simpler_demos --dataset.root="$DEMOS" \
    --steps="$STEPS" --batch_size=32 --num_workers=1 --save_freq=2000 --log_freq=100 --seed="$SEED" \
    --wandb.enable=false --output_dir="$RUN" \
    --use_policy_training_preset=false --optimizer.type=adamw --optimizer.lr=1e-3 \
    --optimizer.weight_decay=0.0 --optimizer.grad_clip_norm=1.0 --scheduler.type=cosine_decay_with_warmup \
    --scheduler.num_warmup_steps=100 --scheduler.num_decay_steps="$STEPS" --scheduler.peak_lr=1e-3 \
    --scheduler.decay_lr=1e-4

# 6. SimplerEnv: the official evaluation episodes of each task, through LeRobot's evaluator.
EVAL="$RUN/eval_$CKPT"
[ -f "$EVAL/eval_info.json" ] || "$BIN/lerobot-eval" --policy.path="$RUN/checkpoints/$CKPT/pretrained_model" --env.type=simpler_widowx \
    --env.task="$TASKS" --env.asset_dir="$ASSETS" --env.observation_height="$OBS" --env.observation_width="$OBS" \
    --env.episodes_per_task="$EVAL_EPISODES" --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 \
    --policy.device=cpu --output_dir="$EVAL"
"$BIN/lerobot-salt-simpler-report" --eval_dir="$EVAL" --task="$TASKS" \
    --episodes_per_task="$EVAL_EPISODES" --asset_dir="$ASSETS"
