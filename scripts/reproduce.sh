#!/usr/bin/env bash
# The exact commands behind the bundled checkpoint, the result tables in docs/results.md and the
# ablation tables in docs/ablation.md.
# Run from the repository root with the venv active (`. .venv/bin/activate`). On the 2-core
# development machine: data ~5 min, training ~55 min, evaluation ~2 min, simulation ~30 min,
# ablation ~2 h.
# Every step resumes where it stopped if interrupted (rerun the script).
set -euo pipefail
RUNS=${RUNS:-runs}
STEPS=${STEPS:-4000}  # the bundled model: 4000 steps (about 55 min here, sharing the CPU)

# 1. training data: 20,000 eight-second windows from 40 SUMO runs on 5x5-grid variants (seed 1)
[ -f "$RUNS/data/grid_s1_20k/manifest.json" ] && grep -q '"complete": true' "$RUNS/data/grid_s1_20k/manifest.json" ||
  int2planner generate --out "$RUNS/data/grid_s1_20k" --network grid --seed 1 --scenarios 20000 --workers 2 --quiet

# 2. the bundled model: preset cpu, AdamW lr 3e-4 (weight decay 0.01), batch 32, bf16-mixed
int2planner train --data "$RUNS/data/grid_s1_20k" --out "$RUNS/cpu_grid_s1_20k" --preset cpu \
  --max-steps "$STEPS" --batch-size 32 --lr 3e-4 --num-workers 1 --val-every 500 --val-batches 13 \
  --checkpoint-every 250 --precision bf16-mixed --quiet

# 3. held-out data from seeds the model never saw: open loop (seed 7) and closed loop (seed 9)
for spec in "grid_s7_eval 7 1000 8" "grid_s9_cl15 9 60 15"; do
  set -- $spec
  [ -f "$RUNS/data/$1/manifest.json" ] && grep -q '"complete": true' "$RUNS/data/$1/manifest.json" ||
    int2planner generate --out "$RUNS/data/$1" --network grid --seed "$2" --scenarios "$3" --horizon-s "$4" --quiet
done

# 4. open-loop evaluation and closed-loop simulation of every planner
mkdir -p "$RUNS/results"
for p in log_replay constant_velocity idm pdm_closed int2planner; do
  ckpt=(); [ "$p" = int2planner ] && ckpt=(--checkpoint "$RUNS/cpu_grid_s1_20k")
  int2planner evaluate --data "$RUNS/data/grid_s7_eval" --planner "$p" "${ckpt[@]}" \
    --out "$RUNS/results/eval_$p.json" --quiet
  for mode in nonreactive reactive; do
    int2planner simulate --data "$RUNS/data/grid_s9_cl15" --planner "$p" "${ckpt[@]}" --mode "$mode" \
      --out "$RUNS/results/sim_${p}_${mode}.json" --quiet
  done
done

# 5. the ablation study of docs/ablation.md: each variant 1,500 steps of preset cpu, two at a time,
#    evaluated on the seed-7 data (about 25 min per pair of variants here)
python scripts/ablation.py --data "$RUNS/data/grid_s1_20k" --eval-data "$RUNS/data/grid_s7_eval" \
  --out "$RUNS/ablation" --preset cpu --max-steps 1500 --workers 2 \
  --variants "route_all,cluster,route_primary,route_all / no prediction,route_all / K=1,route_all / K=2,route_all / K=6,route_all / seed 1,route_all / no RE,cluster / no RE"
