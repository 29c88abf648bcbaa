#!/usr/bin/env bash
# Keep an ablation's small results (metrics.json, metrics.md, ablation.md, timings.json, each run's
# val.csv) without its large checkpoints, figures or data, e.g. to commit them:
#     scripts/keep_results.sh ABLATION_DIR DEST
# `endosim ablate` reuses a run whose evaluations are all there, so copying DEST back into a
# new ablation folder (cp -r DEST/. NEW_DIR/) resumes without retraining the finished runs.
set -euo pipefail
src=${1:?usage: keep_results.sh ABLATION_DIR DEST}
dest=${2:?usage: keep_results.sh ABLATION_DIR DEST}
[ -d "$src" ] || { echo "keep_results: $src is not a folder" >&2; exit 1; }
mkdir -p "$dest"
(cd "$src" && find . \( -name metrics.json -o -name metrics.md -o -name ablation.md -o -name timings.json -o -name val.csv \) -path './*' -print0) |
    while IFS= read -r -d '' f; do
        mkdir -p "$dest/$(dirname "$f")"
        cp "$src/$f" "$dest/$f"
    done
echo "kept $(find "$dest" -type f | wc -l) files in $dest"
