#!/usr/bin/env bash
# One call on the GPU machine (the device tool), after its wheels are staged in /tmp/site:
#   bash benchmarks/device_session.sh bench graph 280     # eager + whole-step graph -> $OUT/bench_reach_graph.json
#   bash benchmarks/device_session.sh bench compiled 280  # + compiled torch terms -> $OUT/bench_reach_compiled.json
#   bash benchmarks/device_session.sh bench both 500      # graph + compiled terms -> $OUT/bench_reach_both.json
#   bash benchmarks/device_session.sh profile 300         # every step variant at 4096 -> $OUT/profile_reach.json
#                                                         # (VARIANTS="graph_compiled": only that one)
#   bash benchmarks/device_session.sh issue5 540          # profile (graph_compiled) then bench both, one call
#   bash benchmarks/device_session.sh issue5b 480         # bench both, then ASAP training with and without the graph
#   bash benchmarks/device_session.sh issue5c 540         # bench both, ASAP training on the defaults, then profile
#   bash benchmarks/device_session.sh seeds 450           # reach PPO/ASAP x 3 seeds, 450 s, resumable
#                                                         # (ALGOS="ppo asap caps l2c2 gradcaps": all five;
#                                                         # carry runs/device/reach_seeds.tar.gz to go on)
#   bash benchmarks/device_session.sh tasks 470           # lift, repose, anymal_rough: PPO and ASAP, seed 42,
#                                                         # all six side by side, 470 s, resumable
#                                                         # (carry runs/device/*.tar.gz from the last call;
#                                                         # TASKS= narrows, TASK_ITERATIONS="lift:1282" stops
#                                                         # a task's runs there, e.g. to equalize them;
#                                                         # SEEDS="42 43 44", ALGOS="ppo asap caps gradcaps")
#                                                         # (seeds and tasks: TRAIN_FLAGS= adds train.py flags
#                                                         # to new runs, e.g. "--mini-batch-layout trajectories")
#   bash benchmarks/device_session.sh tasks_and_seeds 540 # tasks (its variables) and seeds (REACH_ALGOS) at once
#                                                         # (MPS=1: under the CUDA multi-process service)
#   bash benchmarks/device_session.sh training 540        # every task at its reference count, then reach at
#                                                         # 1024/8192/16384, then the update profile at 4096:
#                                                         # env, update (eager/captured, checked) and training
#                                                         # throughput -> $OUT/bench_training.json
#                                                         # (TASKS="repose anymal_rough" SIZES= : only those)
# Results come back through $OUT; run folders live in /tmp while the machine is warm and travel between
# machines as the archives a call writes to $OUT (carry them back as runs/device/<name>.tar.gz).
set -u
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 ASAP_ROBOTICS_ROBOT_DATA=$PWD/.device_robots
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
python -c "import torch, warp, mujoco, mujoco_warp, rsl_rl, tensordict, tensorboard; print('torch', torch.__version__)"
python -c "import triton; print('triton', triton.__version__)" || echo "no triton: torch.compile falls back"

seeds() {
  # Reach, ALGOS (default: PPO and ASAP; #18's table: "ppo asap caps l2c2 gradcaps") x seeds 42-44, all side
  # by side for $1 s, each resumed from runs/device/reach_seeds.tar.gz when that archive came with the call
  # (the one this call writes to $OUT). Runs start fresh otherwise: the checkpoints under
  # results/reach_gpu_h100 are from before the PPO baseline ran through the same loop as ASAP.
  archive=; [ -f runs/device/reach_seeds.tar.gz ] && archive="--archive-in runs/device/reach_seeds.tar.gz"
  extra=; [ -n "${TRAIN_FLAGS:-}" ] && extra="-- $TRAIN_FLAGS"
  python benchmarks/seeds.py --task reach --algos ${ALGOS:-ppo asap} --seeds 42 43 44 --root /tmp/reach_seeds \
    $archive --archive-out "$OUT/reach_seeds.tar.gz" --budget-s "$1" --grace-s 30 $extra > "$OUT/seeds.log" 2>&1
  grep -v "^started" "$OUT/seeds.log" | tail -n 20 | cut -c1-300
}

bench() {
  # $1 = graph: eager and whole-step graph (the graph checked against the eager step first);
  # $1 = compiled: the same with the step's torch part compiled (without the graph if it failed before);
  # $1 = both: the whole-step graph with compiled terms.
  # A capture that fails leaves its process unusable, hence one process (and one device call) per variant.
  sizes=${SIZES:-1024 4096 8192 16384}
  if [ "$1" = graph ]; then
    if timeout "$2" python -m asap_robotics.bench --step-graph --num-envs $sizes --repeats 30 \
        --out "$OUT/bench_reach_graph.json" > "$OUT/bench_graph.log" 2>&1; then
      touch /tmp/step_graph_ok
    else
      echo "--- step-graph bench failed:"; grep -v "^{" "$OUT/bench_graph.log" | tail -n 8 | cut -c1-400
    fi
  else
    # compiled: with the whole-step graph if it worked before; both: with it regardless, timed longer
    graph=; repeats=30
    if [ "$1" = both ]; then graph=--step-graph; repeats=100; elif [ -f /tmp/step_graph_ok ]; then graph=--step-graph; fi
    timeout "$2" python -m asap_robotics.bench $graph --compile-step --num-envs $sizes --repeats $repeats \
      --out "$OUT/bench_reach_$1.json" > "$OUT/bench_$1.log" 2>&1 \
      || { echo "--- $1 bench failed:"; grep -v "^{" "$OUT/bench_$1.log" | tail -n 8 | cut -c1-400; }
  fi
  grep -hE '^\{"check|^\||^device' "$OUT"/bench_*.log | cut -c1-600
}

profile() {
  # VARIANTS (e.g. "graph_compiled") narrows the env-step variants, for a short call.
  # COMPILED_TERMS=1 adds ASAP with its terms compiled (eager loop and captured step).
  timeout "$1" python benchmarks/profile_step.py --num-envs "$(echo ${SIZES:-4096} | cut -d" " -f1)" ${VARIANTS:+--variants $VARIANTS} \
    ${COMPILED_TERMS:+--compiled-terms} \
    --out "$OUT/profile_reach.json" \
    > "$OUT/profile.log" 2>&1 || { echo "--- profile failed:"; tail -n 8 "$OUT/profile.log" | cut -c1-400; }
  python - "$OUT/profile_reach.json" <<'PY'
import json, sys
report = json.load(open(sys.argv[1]))
for name, row in report.items():
    if isinstance(row, dict) and "wall_ms" in row:
        keys = ("wall_ms", "busy_ms", "kernel_sum_ms", "kernels_per_call", "replay_only_wall_ms", "on_env_states_wall_ms",
                "env_over_raw", "env_over_raw_at_rest")
        print(name, {k: round(row[k], 3) for k in keys if k in row})
    elif isinstance(row, dict) and "update_ms" in row:
        extra = {k: v for k, v in row.items() if k.startswith(("first_sync", "difference"))}
        print(name, round(row["update_ms"], 1), row["gpu"]["top_level_aten_ops_per_call"], extra)
    elif isinstance(row, dict) and "error" in row:
        print(name, row["error"])
PY
}

issue5() {
  # Issue #5's two figures in one call of $1 s: the profile of the graph + compiled step and of the
  # updates at 4096 worlds, then the graph + compiled bench, 4096 first. Both write as they go, so what
  # finishes before the call ends comes back.
  start=$SECONDS
  VARIANTS=graph_compiled profile $(($1 * 45 / 100))
  SIZES=${SIZES:-4096 16384 8192 1024} bench both $(($1 - (SECONDS - start) - 10))
}

train_graph() {
  # ASAP on reach for 40 iterations with the defaults (whole-step graph on CUDA), then without the
  # graph: the training loop on the recorded step, and what the graph gains there. GRAPHS="1": only the first.
  for graph in ${GRAPHS:-1 0}; do
    flag=--step-graph; [ "$graph" = 0 ] && flag=--no-step-graph
    timeout "$1" python train.py --task reach --algo asap --max-iterations 40 $flag \
      --run-dir "/tmp/train_graph$graph" > "$OUT/train_graph$graph.log" 2>&1 || echo "--- train (graph=$graph) failed"
    echo "graph=$graph:"; grep -E "^it |^done|Error|error" \
      "$OUT/train_graph$graph.log" | tail -n 5 | cut -c1-300
  done
}

issue5b() {
  # The bench with the raw physics on the env's states (graph + compiled, 4096 first), then training on
  # the recorded step; $1 s in all.
  start=$SECONDS
  SIZES=${SIZES:-4096 16384 8192 1024} bench both $(($1 * 60 / 100))
  train_graph $((($1 - (SECONDS - start) - 10) / 2))
}

issue5c() {
  # All of #5's figures in one call of $1 s, most needed first: the graph + compiled bench (4096 first),
  # 40 iterations of ASAP training on the defaults (recorded step, terms from CUDA graphs), then the
  # profile of the graph + compiled step and of the four updates with what is left.
  start=$SECONDS
  SIZES=${SIZES:-4096 16384 8192 1024} bench both $(($1 * 50 / 100))
  GRAPHS=1 train_graph 120
  VARIANTS=graph_compiled profile $(($1 - (SECONDS - start) - 10))
}

tasks() {
  # PPO and ASAP (seed 42) on lift, repose and anymal_rough at their reference env counts, all six runs at
  # once for $1 s, each resumed from runs/device/<task>.tar.gz when that archive came with the call; the
  # archives of this call come back in $OUT (newest checkpoint, config, metrics, log of every run).
  # First, per task and in parallel, a few steps recorded as a CUDA graph on 64 worlds: it fills Warp's
  # kernel cache for the trainings, and a task whose step cannot be recorded trains without the graph.
  start=$SECONDS
  mkdir -p /tmp/task_runs
  for task in ${TASKS:-lift repose anymal_rough}; do
    timeout 200 python -c "
import torch, tasks
env = tasks.make_env('$task', 64, device='cuda', compile_step=False)
for _ in range(6):
    env.step(torch.zeros(64, env.num_actions, device='cuda'))
torch.cuda.synchronize()
print('$task: step graph ok')" > "/tmp/task_runs/$task.smoke" 2>&1 &
  done
  wait
  budget=$(($1 - (SECONDS - start)))
  for task in ${TASKS:-lift repose anymal_rough}; do
    tail -n 1 "/tmp/task_runs/$task.smoke" | cut -c1-300
    # The captured update is numerically the eager one (checked on the card by the bench) and faster (repose
    # ASAP: 200 -> 172 ms per update on an H100); a resumed run keeps its own setting unless told, and
    # repose's seed-42 runs began without it.
    flags="--capture-update ${TRAIN_FLAGS:-}"
    grep -q "as a CUDA graph failed" "/tmp/task_runs/$task.smoke" && flags="$flags --no-step-graph"
    extra="-- $flags"
    archive=; [ -f "runs/device/$task.tar.gz" ] && archive="--archive-in runs/device/$task.tar.gz"
    iterations=; for item in ${TASK_ITERATIONS:-}; do
      [ "${item%%:*}" = "$task" ] && iterations="--max-iterations ${item##*:}"
    done
    python benchmarks/seeds.py --task "$task" --algos ${ALGOS:-ppo asap} --seeds ${SEEDS:-42} --num-envs "$(num_envs "$task")" \
      --root "/tmp/task_runs/$task" $archive --archive-out "$OUT/$task.tar.gz" --budget-s "$budget" \
      $iterations --grace-s 40 $extra > "/tmp/task_runs/$task.log" 2>&1 &
  done
  wait
  for task in ${TASKS:-lift repose anymal_rough}; do
    echo "== $task"; grep -v "^started" "/tmp/task_runs/$task.log" | tail -n 6 | cut -c1-300
    tail -q -n 2 /tmp/task_runs/"$task"/*/train.log 2>/dev/null | cut -c1-200
  done
}

num_envs() {
  python -c "import sys; sys.path.insert(0, '.'); import tasks; print(tasks.get('$1').num_envs)"
}

training() {
  # Training throughput in one call of $1 s, most needed first, each part writing its JSON as it goes:
  # every task at its reference world count (the recorded, compiled env step as train.py runs it; the
  # captured update checked against the eager one before it is timed), then reach at the other sizes,
  # then, with what is left, the profile of the updates at 4096 worlds (ASAP's terms also compiled inside
  # the captured step). TASKS= and SIZES= narrow or skip (empty) the first two parts, e.g. for a second
  # call when a cold machine's compilations ate the first. The step graph and the compiled step were
  # checked against the eager step in earlier sessions (bench_reach_h100_4096.json); their check is skipped
  # here, since it builds two more envs per task whose first steps compile.
  start=$SECONDS
  common="--step-graph --compile-step --no-step-check --repeats ${REPEATS:-30} --train-iterations ${ITERATIONS:-15}"
  tasks=${TASKS-reach lift repose anymal_rough}
  sizes=${SIZES-1024 8192 16384}
  if [ -n "$tasks" ]; then
    timeout $(($1 * 65 / 100)) python -m asap_robotics.bench $common --tasks $tasks \
      --out "$OUT/bench_training_reference.json" > "$OUT/bench_training_reference.log" 2>&1 \
      || { echo "--- reference-size bench stopped:"; grep -v "^{" "$OUT/bench_training_reference.log" | tail -n 8 | cut -c1-400; }
  fi
  if [ -n "$sizes" ]; then
    timeout $(($1 * 92 / 100 - (SECONDS - start))) python -m asap_robotics.bench $common --tasks reach \
      --num-envs $sizes --out "$OUT/bench_training_reach_sizes.json" > "$OUT/bench_training_reach_sizes.log" 2>&1 \
      || { echo "--- reach-size bench stopped:"; grep -v "^{" "$OUT/bench_training_reach_sizes.log" | tail -n 8 | cut -c1-400; }
  fi
  python - "$OUT" <<'PY'
import json, os, sys
from asap_robotics import bench
from asap_robotics.files import write_json
out = sys.argv[1]
parts = [os.path.join(out, f"bench_training_{name}.json") for name in ("reference", "reach_sizes")]
reports = [json.load(open(path)) for path in parts if os.path.exists(path)]
if reports:
    rows = [row for report in reports for row in report["rows"]]
    rows.sort(key=lambda row: (row["task"] != "reach", row["task"], row["num_envs"]))
    checks = {f"{i}:{name}": check for i, report in enumerate(reports) for name, check in report["checks"].items()}
    merged = {"device": reports[0]["device"], "checks": checks, "rows": rows,
              "table": bench.format_table(rows), "reference_table": bench.format_reference_table(rows)}
    write_json(os.path.join(out, "bench_training.json"), merged)
    print("device:", merged["device"]); print(merged["table"]); print(); print(merged["reference_table"])
    for row in rows:
        print(row["task"], row["num_envs"], "captured vs eager:", row["captured_vs_eager"],
              "syncs/update:", row.get("host_syncs_per_update"), "syncs/rollout step:", row.get("host_syncs_per_rollout_step"))
    print("failed capture:", {name: check for name, check in checks.items() if name.endswith("failed_capture")})
PY
  left=$(($1 - (SECONDS - start) - 15))
  if [ "$left" -gt 40 ]; then VARIANTS=graph_compiled COMPILED_TERMS=1 profile "$left"; fi
}

tasks_and_seeds() {
  # The task runs (tasks, with its TASKS/TASK_ITERATIONS/SEEDS/ALGOS) and the reach seeds (seeds, with
  # REACH_ALGOS as its ALGOS) on one GPU at once for $1 s: a call that a few large runs would leave
  # mostly idle fills it with the small ones. Reach's kernels are compiled first, once, not by every run.
  # MPS=1 runs them under the CUDA multi-process service, so that the processes' kernels share the GPU
  # instead of taking turns (tiny reach kernels leave most of it idle otherwise); it is stopped at the end.
  start=$SECONDS
  if [ -n "${MPS:-}" ]; then
    if nvidia-cuda-mps-control -d && python -c "import torch; torch.ones(1, device='cuda').sum().item()"; then
      echo "MPS on"
    else
      echo quit | nvidia-cuda-mps-control 2>/dev/null; MPS=; echo "MPS did not start: the runs take turns on the GPU"
      # fewer reach runs then, each trained further (REACH_ALGOS_WITHOUT_MPS, e.g. "ppo asap")
      REACH_ALGOS=${REACH_ALGOS_WITHOUT_MPS:-${REACH_ALGOS:-}}
    fi
  fi
  tasks $(($1 - 5)) > "$OUT/tasks.out" 2>&1 & tasks_pid=$!
  timeout 200 python -c "
import torch, tasks
env = tasks.make_env('reach', 64, device='cuda', compile_step=False)
for _ in range(6):
    env.step(torch.zeros(64, env.num_actions, device='cuda'))
torch.cuda.synchronize()
print('reach: kernels compiled')" 2>&1 | tail -n 1 | cut -c1-300
  ALGOS=${REACH_ALGOS:-ppo asap} seeds $(($1 - 5 - (SECONDS - start)))
  wait $tasks_pid
  cat "$OUT/tasks.out"
  nvidia-smi --query-gpu=utilization.gpu,memory.used --format=csv,noheader
  if [ -n "${MPS:-}" ]; then echo quit | nvidia-cuda-mps-control; fi
}

case "$1" in
  seeds) seeds "${2:-450}" ;;
  bench) bench "${2:-graph}" "${3:-280}" ;;
  profile) profile "${2:-300}" ;;
  issue5) issue5 "${2:-540}" ;;
  issue5b) issue5b "${2:-480}" ;;
  issue5c) issue5c "${2:-540}" ;;
  tasks) tasks "${2:-470}" ;;
  training) training "${2:-540}" ;;
  tasks_and_seeds) tasks_and_seeds "${2:-540}" ;;
esac
