#!/bin/bash
# usage: docs/results/width-study/eval.sh NAME CHECKPOINT: one thread; tuning seeds 5007 (all datasets), 5008 (hard
# datasets), 6001-6002 (3DLoMatch-like, with true matches per pair); the real samples of ../shared/data
set -e
cd "$(git rev-parse --show-toplevel)"
N=$1; W=$2; O=runs/width-study/eval-$N  # outputs under runs/ (not tracked)
export OMP_NUM_THREADS=1
.venv/bin/bufferx benchmark --suite sim --pairs-per-dataset 3 --methods bufferx@$W --datasets all --engine process --workers 1 --out $O/tuning-5007 --split tuning --seed 5007
.venv/bin/bufferx benchmark --suite sim --pairs-per-dataset 5 --methods bufferx@$W --datasets 3dlomatch,tiers,kitti,wod,eth --engine process --workers 1 --out $O/tuning-5008-hard --split tuning --seed 5008
.venv/bin/bufferx validate --weights $W --real-data ../shared/data --pairs-per-seed 0 --out $O/real.json
for s in 6001 6002; do .venv/bin/python benchmarks/failure_modes.py --tuning --seed $s --pairs 12 --weights $W > $O/lomatch-$s.txt; done
echo done
