#!/usr/bin/env bash
# The exact commands behind docs/closed_loop.md, docs/results.md and docs/ablation.md, and the
# cross-map model of docs/closed_loop.md (the bundled checkpoint, int2planner-cpu-grid, was trained
# with the commands in its README: src/int2planner/planners/weights/int2planner-cpu-grid/).
# Run from the repository root with the venv active (`. .venv/bin/activate`), with OSM_DIR set to a
# folder holding the OpenStreetMap extracts monaco.osm.gz, bautzen.osm.gz and krems.osm.gz
# (OpenStreetMap data, ODbL; the ones used here are GraphHopper's routing-test extracts).
# On the 2-core development machine: data ~25 min, training ~40 min, closed loop ~2.5 h.
# Every step resumes where it stopped if interrupted (rerun the script).
set -euo pipefail
RUNS=${RUNS:-runs}
OSM_DIR=${OSM_DIR:?set OSM_DIR to the folder with the OpenStreetMap extracts}
complete() { [ -f "$RUNS/data/$1/manifest.json" ] && grep -q '"complete": true' "$RUNS/data/$1/manifest.json"; }
gen() { # name network seed scenarios horizon
  complete "$1" || int2planner generate --out "$RUNS/data/$1" --network "$2" --seed "$3" --scenarios "$4" \
    --horizon-s "$5" --quiet
}

# 0. SUMO networks from the OpenStreetMap extracts (netconvert ships with eclipse-sumo)
mkdir -p "$RUNS/osm"
for n in monaco bautzen krems; do
  [ -f "$RUNS/osm/$n.net.xml" ] || netconvert --osm-files "$OSM_DIR/$n.osm.gz" --geometry.remove --ramps.guess \
    --tls.guess-signals --tls.join --tls.default-type actuated --remove-edges.isolated \
    --keep-edges.components 1 --keep-edges.by-vclass passenger --sidewalks.guess --crossings.guess \
    -o "$RUNS/osm/$n.net.xml"
done

# 1. training data across map types (8 s windows), merged into one dataset
gen random_s101_5k random 101 5000 8
gen spider_s102_5k spider 102 5000 8
gen grid_s103_5k grid 103 5000 8
gen monaco_s104_2k "$RUNS/osm/monaco.net.xml" 104 2000 8
gen bautzen_s106_1k "$RUNS/osm/bautzen.net.xml" 106 1000 8
complete mixed_18k || int2planner merge "$RUNS"/data/{grid_s103_5k,random_s101_5k,spider_s102_5k,monaco_s104_2k,bautzen_s106_1k} \
  --out "$RUNS/data/mixed_18k" --overwrite

# 2. the cross-map model: preset cpu (B-spline heads), ego-state dropout 0.5, fp32, 3000 steps
int2planner train --data "$RUNS/data/mixed_18k" --out "$RUNS/cpu_mixed_dropout" --preset cpu \
  --max-steps 3000 --batch-size 32 --lr 3e-4 --lr-schedule cosine --warmup-steps 150 --ego-dropout 0.5 \
  --num-workers 1 --val-every 500 --val-batches 10 --checkpoint-every 250 --precision 32-true --quiet
mkdir -p "$RUNS/cpu_mixed_dropout_dropped"
for f in model.safetensors config.json intentions.npz; do
  ln -sf "../cpu_mixed_dropout/$f" "$RUNS/cpu_mixed_dropout_dropped/$f"
done
echo '{"ego_state": "dropped"}' > "$RUNS/cpu_mixed_dropout_dropped/planner.json"

# 3. held-out data: open loop (grid seed 7), closed loop (15 s) on grid seed 9, random seed 201,
#    spider seed 202 and Krems (an OpenStreetMap network no model trained on)
gen grid_s7_eval grid 7 1000 8
gen cl_grid_s9 grid 9 60 15
gen cl_random_s201 random 201 40 15
gen cl_spider_s202 spider 202 40 15
gen cl_krems_s203 "$RUNS/osm/krems.net.xml" 203 40 15

# 4. docs/closed_loop.md: plan execution and the speed-copying diagnosis, on the checkpoint of
#    main before this work (int2planner-cpu-grid, restored from git)
mkdir -p "$RUNS/cpu_grid_main"
for f in model.safetensors config.json intentions.npz; do
  git show "3b98210:src/int2planner/planners/weights/int2planner-cpu-grid/$f" > "$RUNS/cpu_grid_main/$f"
done
python scripts/tracker_jitter.py --old 3b98210 --seeds 5
python scripts/diagnose_closed_loop.py --data "$RUNS/data/cl_grid_s9" --checkpoint "$RUNS/cpu_grid_main" \
  --limit 8 --out "$RUNS/cl/diag_bundled.json"
# (the bundled checkpoint is this same checkpoint of main: step 5 runs it closed loop)

# 5. closed loop on every test set (docs/results.md), then the tables. Labels: int2planner = the
#    bundled checkpoint; int2planner-mixed = the cross-map dropout model (ego state dropped);
#    int2planner-mixed-full = the same weights with the full ego state. Grid: all 60 scenarios;
#    the other sets: their first 20 (what the session had time for), non-reactive.
mkdir -p "$RUNS/cl"
sim() { # data label mode limit [checkpoint]
  local out="$RUNS/cl/$1_$2_$3.json" p=int2planner ck=() lim=()
  [ -f "$out" ] && return 0
  case "$2" in int2planner*) [ -n "${5:-}" ] && ck=(--checkpoint "$5") ;; *) p=$2 ;; esac
  [ "$4" != all ] && lim=(--limit "$4")
  int2planner simulate --data "$RUNS/data/$1" --planner "$p" "${ck[@]}" --mode "$3" "${lim[@]}" --out "$out" --workers 2 --quiet
}
for p in idm pdm_closed int2planner; do for m in nonreactive reactive; do sim cl_grid_s9 $p $m all; done; done
sim cl_grid_s9 int2planner-mixed nonreactive all "$RUNS/cpu_mixed_dropout_dropped"
sim cl_grid_s9 int2planner-mixed reactive all "$RUNS/cpu_mixed_dropout_dropped"
sim cl_grid_s9 int2planner-mixed-full nonreactive all "$RUNS/cpu_mixed_dropout"
sim cl_random_s201 int2planner-mixed nonreactive 20 "$RUNS/cpu_mixed_dropout_dropped"
for d in cl_random_s201 cl_spider_s202 cl_krems_s203; do
  for p in idm pdm_closed int2planner; do sim $d $p nonreactive 20; done
done
python scripts/network_table.py "$RUNS/cl" cl_grid_s9 cl_random_s201 cl_spider_s202 cl_krems_s203

# 6. open loop on the grid seed-7 windows and, with REAL_DIR set (a folder with av2/ and
#    scenarionet/: the Argoverse 2 and nuScenes samples of the av2-api and ScenarioNet test data),
#    on real logs
sets=(grid_s7_eval)
if [ -n "${REAL_DIR:-}" ]; then
  int2planner convert av2 "$REAL_DIR/av2" --out "$RUNS/data/real_av2" --overwrite
  int2planner convert scenarionet "$REAL_DIR/scenarionet" --out "$RUNS/data/real_nuscenes" --overwrite
  sets+=(real_av2 real_nuscenes)
fi
for d in "${sets[@]}"; do
  for p in constant_velocity idm pdm_closed int2planner; do
    int2planner evaluate --data "$RUNS/data/$d" --planner "$p" --out "$RUNS/cl/eval_${d%_eval}_$p.json" --quiet
  done
  for v in mixed:cpu_mixed_dropout_dropped mixed-full:cpu_mixed_dropout; do
    int2planner evaluate --data "$RUNS/data/$d" --planner int2planner --checkpoint "$RUNS/${v#*:}" \
      --out "$RUNS/cl/eval_${d%_eval}_int2planner-${v%%:*}.json" --quiet
  done
done
python scripts/network_table.py "$RUNS/cl" --open-loop grid_s7 real_av2 real_nuscenes

# 7. the (open-loop) ablation study of docs/ablation.md, on the grid data of the previous
#    checkpoint: int2planner generate --out $RUNS/data/grid_s1_20k --network grid --seed 1 --scenarios 20000
if complete grid_s1_20k; then
  python scripts/ablation.py --data "$RUNS/data/grid_s1_20k" --eval-data "$RUNS/data/grid_s7_eval" \
    --out "$RUNS/ablation" --preset cpu --max-steps 1500 --workers 2 \
    --variants "route_all,cluster,route_primary,route_all / no prediction,route_all / K=1,route_all / K=2,route_all / K=6,route_all / seed 1,route_all / no RE,cluster / no RE"
fi

# 8. 2026-12-17: the grid test set again with nuPlan's comfort method and rear-axle convention
#    (docs/benchmark.md), one worker, one thread; the old metric from commit f6a8891 for log replay
mkdir -p "$RUNS/cl17"
for m in nonreactive reactive; do
  for p in log_replay idm pdm_closed int2planner; do
    out="$RUNS/cl17/cl_grid_s9_${p}_$m.json"
    [ -f "$out" ] || int2planner simulate --data "$RUNS/data/cl_grid_s9" --planner "$p" --mode "$m" --out "$out" --workers 1 --quiet
  done
done
old="$RUNS/cl17/old_metric_f6a8891_cl_grid_s9_log_replay.json"
if [ ! -f "$old" ]; then
  git worktree add -f /tmp/int2planner_f6a8891 f6a8891
  PYTHONPATH=/tmp/int2planner_f6a8891/src python -c "import sys; from int2planner.cli import main; sys.exit(main(sys.argv[1:]))" \
    simulate --data "$RUNS/data/cl_grid_s9" --planner log_replay --mode nonreactive --out "$old" --workers 1 --quiet
  git worktree remove --force /tmp/int2planner_f6a8891
fi
python scripts/network_table.py "$RUNS/cl17" cl_grid_s9
python scripts/jitter_comfort.py --data "$RUNS/data/cl_grid_s9" --limit 6
python scripts/inject_metric_errors.py

# 9. 2026-12-17: what the bundled checkpoint's failed grid scenarios fail on (docs/closed_loop.md,
#    section 5), then three fine-tunes of it (section 6), closed loop on the same 60 scenarios
python scripts/closed_loop_failures.py starts "$RUNS/data/grid_s7_eval" > "$RUNS/cl17/starts_bundled.txt"
python scripts/closed_loop_failures.py stuck "$RUNS/data/cl_grid_s9" grid-s9-r000_car_114_00460 \
  grid-s9-r000_car_115_00380 > "$RUNS/cl17/stuck_bundled.txt"
python scripts/closed_loop_failures.py offroad "$RUNS/data/cl_grid_s9" grid-s9-r000_car_96_00480 \
  grid-s9-r000_car_66_00080 grid-s9-r000_car_85_00600 grid-s9-r000_truck_8_00240 grid-s9-r000_car_52_00360 \
  grid-s9-r000_car_21_00880 grid-s9-r000_car_101_00120 grid-s9-r000_truck_1_00480 grid-s9-r000_car_103_00520 \
  grid-s9-r000_truck_10_00660 > "$RUNS/cl17/offroad_bundled.txt"
ft() {  # ft NAME DATA FLAGS...: 1,500 steps from the bundled checkpoint
  local name=$1 data=$2; shift 2
  int2planner train --data "$RUNS/data/$data" --out "$RUNS/$name" --init-from bundled --max-steps 1500 \
    --batch-size 32 --lr 1e-4 --lr-schedule cosine --warmup-steps 50 --num-workers 1 --val-every 500 \
    --val-batches 10 --checkpoint-every 250 --quiet "$@"
}
ft ft_dropout mixed_18k --ego-dropout 0.5
ft ft_perturb mixed_18k --state-perturbation 0.5
ft ft_perturb_grid grid_s103_5k --state-perturbation 0.5
ft ft_both_grid grid_s103_5k --ego-dropout 0.5 --state-perturbation 0.5
echo '{"ego_state": "standstill"}' > "$RUNS/ft_both_grid/planner.json"
mkdir -p "$RUNS/ft_dropout_standstill" "$RUNS/cl17ft"
for f in model.safetensors config.json intentions.npz; do ln -sf "../ft_dropout/$f" "$RUNS/ft_dropout_standstill/$f"; done
echo '{"ego_state": "standstill"}' > "$RUNS/ft_dropout_standstill/planner.json"
for ck in ft_dropout ft_dropout_standstill ft_perturb ft_perturb_grid ft_both_grid; do
  out="$RUNS/cl17ft/grid_s9_${ck}_nr.json"
  [ -f "$out" ] || int2planner simulate --data "$RUNS/data/cl_grid_s9" --planner int2planner \
    --checkpoint "$RUNS/$ck" --mode nonreactive --workers 1 --quiet --out "$out"
done

# 10. 2026-12-17: PDM-Closed after its fixes against IDM (docs/closed_loop.md, section 7)
for set in random_s201 spider_s202 krems_s203; do
  python scripts/pdm_vs_idm.py "$RUNS/data/cl_$set" 20 nonreactive "$RUNS/pdm_vs_idm_v2" --step-budget-s 5 --save-episodes
done

# 11. 2026-12-17 (third session): Int2Planner* (docs/hybrid.md): the tuning runs on the first 10
#     grid scenarios, then all 60 non-reactive and reactive (docs/results.md, "Int2Planner*")
mkdir -p "$RUNS/hyb"
for mode in nonreactive reactive; do
  out="$RUNS/hyb/grid60_${mode}.json"
  [ -f "$out" ] || int2planner simulate --data "$RUNS/data/cl_grid_s9" --planner int2planner_hybrid \
    --mode "$mode" --step-budget-s 5 --quiet --out "$out"
done
OMP_NUM_THREADS=1 python benchmarks/bench_hybrid.py --data "$RUNS/data/cl_grid_s9"

# 12. 2026-12-17: the paper's Table 1 on the mixed benchmark (benchmarks/splits/README.md builds
#     runs/data/bench_mixed and the split files); resumable: run it again after an interruption
python scripts/table1.py --data "$RUNS/data/bench_mixed" --val benchmarks/splits/val.json \
  --hard benchmarks/splits/hard.json --out "$RUNS/table1" --splits hard --step-budget-s 5 \
  --planners int2planner_hybrid pdm_closed int2planner idm log_replay

# 13. 2026-12-17 (fourth session): the hybrid's follower and onset rules on the first 20 scenarios
#     of the older random/spider/Krems sets (docs/hybrid.md), the tracker A/B (docs/closed_loop.md
#     section 8; run the first command at 4e2bb70 and the second on main for the comparison), and
#     the paper's Table 1 on val and hard with the default 1 s budget in compute time
#     (docs/results.md)
for set in random_s201 spider_s202 krems_s203; do
  int2planner simulate --data "$RUNS/data/cl_$set" --limit 20 --planner int2planner_hybrid \
    --mode nonreactive --step-budget-s 5 --quiet --out "$RUNS/s4/dev_$set.json"
done
for p in int2planner pdm_closed; do
  int2planner simulate --data "$RUNS/data/cl_grid_s9" --limit 20 --planner "$p" --mode nonreactive \
    --step-budget-s 5 --quiet --out "$RUNS/s4/trk_grid20_$p.json"
done
python scripts/table1.py --data "$RUNS/data/bench_mixed" --val benchmarks/splits/val.json \
  --hard benchmarks/splits/hard.json --out "$RUNS/s4/t1new" --workers 2 \
  --planners int2planner_hybrid pdm_closed int2planner idm log_replay

# 14. 2026-12-17 (fifth session): Int2Planner*'s selection by progress (docs/hybrid.md) on the
#     first 20 scenarios of the random and spider dev sets, against the rule before (by
#     confidence, 3 candidates), and the paper's Table 1 with every row on the same code
#     (docs/results.md); the Table 1 run resumes, and reuses finished results made with the same
#     settings
for set in random_s201 spider_s202; do
  int2planner simulate --data "$RUNS/data/cl_$set" --limit 20 --planner int2planner_hybrid \
    --mode nonreactive --step-budget-s 5 --quiet --out "$RUNS/s5/dev_$set.json"
  int2planner simulate --data "$RUNS/data/cl_$set" --limit 20 --planner int2planner_hybrid \
    --planner-option selection=confidence --planner-option candidates=3 \
    --mode nonreactive --step-budget-s 5 --quiet --out "$RUNS/s5/dev_${set}_confidence.json"
done
OMP_NUM_THREADS=1 python benchmarks/bench_hybrid.py --data "$RUNS/data/cl_grid_s9" --scenarios 3 --steps 10
python scripts/table1.py --data "$RUNS/data/bench_mixed" --val benchmarks/splits/val.json \
  --hard benchmarks/splits/hard.json --out "$RUNS/s5/t1" --workers 2 \
  --planners log_replay idm pdm_closed int2planner int2planner_hybrid
