#!/usr/bin/env bash
# Keep the finished runs of a training folder in git: copy each run whose every seed is done from
# SRC (e.g. sweeps/k6) to results/runs/NAME, seed folders only (policies, run.json, config.toml,
# episodes.csv, evals.csv), without the group checkpoints (their replay buffers are tens of MB).
#   bash results/runs/keep.sh sweeps/k6 [NAME]
# To go on training: cp -r results/runs/NAME sweeps/NAME, then the command in results/runs/README.md;
# the kept runs are skipped (their seed folders record them finished) and the next run starts.
set -euo pipefail
src=$1
dest="$(cd "$(dirname "$0")" && pwd)/${2:-$(basename "$src")}"
python - "$src" "$dest" <<'PY'
import shutil
import sys
from pathlib import Path

from uavmj.agents.runlog import copy_run_folder
from uavmj.experiments.status import folder_status

src, dest = Path(sys.argv[1]), Path(sys.argv[2])
for run in folder_status(src):
    if run["done"] != len(run["seeds"]):
        print(f"{run['name']}: {run['done']}/{len(run['seeds'])} seeds done, not kept")
        continue
    for r in run["runs"]:
        here = Path(r["path"])
        copy_run_folder(here, dest / here.relative_to(src))
    print(f"{run['name']}: kept {len(run['runs'])} seeds in {dest}")
if (src / "groups.json").is_file():
    shutil.copy2(src / "groups.json", dest / "groups.json")
PY
