#!/usr/bin/env bash
# The paper's two ablations on synthetic data, every arm with the same (reduced) budget:
#   baseline  permutation-equivalent modelling (full groups), edge direction weight 5e-3
#   fixed     fixed-order modelling (one permutation per element)
#   no-dir    edge direction weight 0
# Each arm trains `small` from scratch for EPOCHS epochs (seed 0) and is evaluated on the
# validation split; the table for docs/ablations.md is printed at the end.
#
#   scripts/ablations.sh DATA_ROOT RUNS_DIR      # DATA_ROOT from maptr-synth (see the doc)
#   EPOCHS=1 scripts/ablations.sh ...            # the budget (default 1 epoch)
# A stopped run resumes where it stopped when the script is started again.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/.venv/bin"
data="${1:?data root}"
runs="${2:?runs folder}"
epochs="${EPOCHS:-1}"
common=(--config small --dataroot "$data" --version v1.0-synth --lr 2e-3 --backbone-lr-mult 1.0
        --warmup-steps 300 --batch-size 4 --workers 1 --epochs "$epochs" --ckpt-every 200
        --val-split '' --seed 0)
declare -A arms=(
  [baseline]="--permutation-group full --dir-weight 0.005"
  [fixed]="--permutation-group fixed --dir-weight 0.005"
  [no-dir]="--permutation-group full --dir-weight 0"
)
tables=()
results=()
for arm in baseline fixed no-dir; do
  out="$runs/$arm"
  if [[ ! -f "$out/done" ]]; then
    resume=()
    [[ -f "$out/last.pt" ]] && resume=(--resume)
    # shellcheck disable=SC2086
    "$bin/maptr-train" "${common[@]}" ${arms[$arm]} --out "$out" "${resume[@]}"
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
# How much of each difference is the choice of validation scenes: paired scene bootstrap.
"$bin/maptr-compare" --gt "$runs/val_gt.json" --dataroot "$data" --version v1.0-synth \
  --json "$runs/compare.json" --plot "$runs/compare.png" --pictures "$runs/pictures" \
  "${results[@]}"
