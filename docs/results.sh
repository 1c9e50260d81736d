#!/usr/bin/env bash
# Every experiment of the README's first result sections (the papers' algorithm and the first
# remedies, today's --preset v1), then its tables: `bash docs/results.sh [OUTDIR]`.
# About 20 minutes on 2 cores. Then `.venv/bin/python docs/figures.py OUTDIR` remakes docs/figures/.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/results}
E=".venv/bin/dynafleet experiment --quiet --report none"
M2=mazes/two_robot.maze
mkdir -p "$OUT"
$E --preset v1 --maze mazes/seed2_fig2.maze --agents 1 --trials 5 --runs 200 --planning 50 --no-symmetric --out "$OUT/seed2_default"
$E --maze mazes/seed2_fig2.maze --agents 1 --trials 5 --runs 200 --planning 50 --no-symmetric --preset paper --out "$OUT/seed2_paper"
$E --preset v1 --maze $M2 --agents 1,2,4 --trials 10 --runs 100 --out "$OUT/coop_default"
$E --maze $M2 --agents 1,2,4 --trials 10 --runs 100 --preset paper --max-decisions 10000 --out "$OUT/coop_paper"
for a in paper; do $E --preset v1 --maze $M2 --agents 1 --trials 10 --runs 200 --actor $a --max-decisions 10000 --out "$OUT/actor_paper"; done
for w in 3 5 8; do $E --preset v1 --maze $M2 --agents 1 --trials 10 --runs 200 --w-max $w --max-decisions 10000 --out "$OUT/actor_w$w"; done
$E --preset v1 --maze $M2 --agents 2 --trials 10 --runs 100 --loss 0,0.25,0.5,1.0 --out "$OUT/loss_default"
$E --preset v1 --maze $M2 --agents 2 --trials 10 --runs 100 --merge mirrored,literal --share-free off --max-decisions 10000 --out "$OUT/merge_default"
$E --preset v1 --maze $M2 --agents 2 --trials 10 --runs 100 --merge mirrored,literal --actor paper --share-free off --max-decisions 10000 --out "$OUT/merge_paperactor"
$E --preset v1 --maze $M2 --agents 2,4 --trials 10 --runs 100 --escape paper --share-free off --max-decisions 10000 --out "$OUT/escape_paper"
$E --preset v1 --maze $M2 --agents 1,2,4 --trials 10 --runs 100 --share-free off --out "$OUT/coop_sharefree_off"
$E --preset v1 --maze $M2 --agents 1 --trials 10 --runs 100 --planning 0,5,10,50,100 --max-decisions 10000 --out "$OUT/planning"
$E --preset v1 --maze $M2 --agents 1,2 --trials 10 --runs 100 --learner dyna-q --max-decisions 10000 --out "$OUT/dynaq"
.venv/bin/python docs/tables.py "$OUT"/*/
