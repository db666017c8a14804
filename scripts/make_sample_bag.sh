#!/usr/bin/env bash
# Regenerates the sample bag in test/data/: one synthetic scene (20 s, 40 key frames) with
# images at 0.2 scale (320x180), converted to rosbag2 (mcap). With a shipped model in
# models/, also the golden output bag of that model (the offline run of the node's pipeline).
#
#   scripts/make_sample_bag.sh            # uses .venv
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="$root/.venv/bin"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

"$bin/maptr-synth" --out "$work/data" --scenes 1 --val-scenes 0 --seed 20261212 \
  --image-scale 0.2 --quiet
rm -rf "$root/test/data/sample_scene"
"$bin/maptr-bag" convert --dataroot "$work/data" --version v1.0-synth \
  --out "$root/test/data/sample_scene"
if [[ -f "$root/models/maptr_default.pt" ]]; then
  rm -rf "$root/test/data/sample_scene_golden"
  "$bin/maptr-bag" offline "$root/test/data/sample_scene" \
    --checkpoint "$root/models/maptr_default.pt" --out "$root/test/data/sample_scene_golden" \
    --tracking-frame map
fi
du -sh "$root"/test/data/sample_scene*
