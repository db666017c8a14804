#!/usr/bin/env bash
# Fine-tuning to a new rig (issue #42 item 5): what carries over from a nuScenes-rig model to
# a rig unlike nuScenes' (config/rigs/four_cam_robot.yaml: four 960x600 cameras 0.9 m up,
# 90/110/110/70-degree fields of view), measured as validation mAP after the same short
# budget, from scratch and from the shipped model, with paired scene-bootstrap intervals.
#
#   scripts/rig_finetune.sh DATA_ROOT RUNS_DIR     # writes the data first if DATA_ROOT lacks it
#   EPOCHS=2 SCENES=60 scripts/rig_finetune.sh ...  # the budget and the data (defaults 2, 60)
#
# Both arms train `small` for the rig (--rig), same seed, schedule and data; "shipped" starts
# from models/maptr_default.pt (--init-weights): every weight carries over except the
# per-camera embeddings, which start fresh (maptr-train says so on stderr, kept in the log).
# A stopped run resumes where it stopped when the script is started again. Costs: about the
# shipped model's recipe per epoch (docs/training.md); not run in the project's CI.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/.venv/bin"
data="${1:?data root}"
runs="${2:?runs folder}"
epochs="${EPOCHS:-2}"
scenes="${SCENES:-60}"
rig="$root/config/rigs/four_cam_robot.yaml"
mkdir -p "$runs"
if [[ ! -f "$data/v1.0-synth/scene.json" ]]; then
  "$bin/maptr-synth" --rig "$rig" --out "$data" --scenes "$scenes" --val-scenes $((scenes / 5)) \
    --seed 4242 --image-scale 0.5 --workers 2
fi
common=(--config small --dataroot "$data" --version v1.0-synth --rig "$rig" --lr 2e-3
        --backbone-lr-mult 1.0 --warmup-steps 300 --batch-size 4 --workers 1
        --epochs "$epochs" --ckpt-every 200 --val-split '' --seed 0)
declare -A arms=(
  [scratch]=""
  [shipped]="--init-weights $root/models/maptr_default.pt"
)
tables=()
results=()
for arm in scratch shipped; do
  out="$runs/$arm"
  if [[ ! -f "$out/done" ]]; then
    resume=()
    [[ -f "$out/last.pt" ]] && resume=(--resume)
    # shellcheck disable=SC2086
    "$bin/maptr-train" "${common[@]}" ${arms[$arm]} --out "$out" "${resume[@]}" \
      2> >(tee -a "$runs/$arm.stderr" >&2)
    touch "$out/done"
  fi
  if [[ ! -f "$out/val.json" ]]; then
    "$bin/maptr-eval" --checkpoint "$out/last.pt" --dataroot "$data" --version v1.0-synth \
      --split val --workers 1 --json "$out/val.json" --save-results "$out/val_results.json" \
      --save-gt "$runs/val_gt.json"
  fi
  tables+=("$arm=$out/val.json")
  results+=("$arm=$out/val_results.json")
done
"$bin/python" "$root/scripts/eval_table.py" "${tables[@]}"
# mAP of each arm and of their difference with paired scene-bootstrap intervals
"$bin/maptr-compare" --gt "$runs/val_gt.json" --dataroot "$data" --version v1.0-synth \
  --json "$runs/compare.json" --plot "$runs/compare.png" "${results[@]}"
