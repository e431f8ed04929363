#!/usr/bin/env bash
# One GPU session's benchmarks, in parts that each fit one device call (10 minutes). Run from the
# repository root on the GPU machine after the runtime is installed (shared/device/README.md):
#
#     export PYTHONPATH=/tmp/site:$PWD && bash benchmarks/gpu_session.sh PART
#
# Logs go to $OUT/<part>-<step>.log (default ./gpu-logs); each step's last lines are printed.
# Parts: quick (the minimum when device time is short: the replanning rate at N = 1000, H = 15 with
# contact + risk + gate with the device defaults, the loop's torch ops, the risk cost for 15,000 states, the refinement on the device), speed (issues 11 and 16: replanning
# rate, risk cost, peers, CUDA tests), gate and gate2 (issue 16: the refinement on the GPU against the host, a cProfile), rollouts
# (issue 14: the Newton rollout's CUDA graph against direct launches, every backend's time), fast (issue 16: the
# through-obstacles task table with MPPI's graph and speculation on against both off), tasks (issue 11: the through-obstacles protocol), table2
# (issue 14: an experiment grid in parallel shards, resumable), units (issue 11's protocol at N = 1000 with R runs
# per task, as parallel processes over (scene, dynamics, tasks) units; resumable on a warm machine).
#
# The runtime's parts no longer fit beside the tracked tree in one call each: after prepare.sh, run
# benchmarks/devcarry_repack.sh (five parts; it prints the calls).
#
# Run it from a committed snapshot, not the live working tree (others edit it while a call runs):
# carry `git archive --format=tar.gz -o .devcarry/d/repo.tar.gz HEAD` in the fourth call and
#     mkdir -p /tmp/repo && tar xzf .devcarry/d/repo.tar.gz -C /tmp/repo && cd /tmp/repo &&
#     echo HASH > COMMIT && export PYTHONPATH=/tmp/site:/tmp/repo && bash benchmarks/gpu_session.sh quick
# (HASH: `git rev-parse HEAD` here; the results then carry it as their commit). Where the tarball
# does not fit beside the tree in one call's carry, a clean working tree is that commit: copy it
#     mkdir -p /tmp/repo && tar cf - --exclude=./.devcarry --exclude=./.git . | tar xf - -C /tmp/repo
# and export RISKMPPI_COMMIT=HASH (it names the commit over any .git the machine's copy holds)
set -uo pipefail
part=${1:?part: quick | speed | gate | gate2 | rollouts | fast | tasks | table2 | units}
out=${OUT:-gpu-logs}
mkdir -p "$out"
py=python3
# a snapshot without .git (git archive): the results name its commit from ./COMMIT, if the caller left one
if [ -z "${RISKMPPI_COMMIT:-}" ] && [ -f COMMIT ] && ! git rev-parse HEAD >/dev/null 2>&1; then
  RISKMPPI_COMMIT=$(cat COMMIT)
  export RISKMPPI_COMMIT
fi

step() {  # step NAME SECONDS COMMAND...: run with a time limit, log, print the tail
  local name=$1 limit=$2
  shift 2
  echo "=== $name ($(date +%T))"
  timeout "$limit" "$@" >"$out/$part-$name.log" 2>&1
  echo "exit $? after $SECONDS s in all"
  grep -v -e '^Warp ' -e 'Module ' "$out/$part-$name.log" | tail -n "${TAIL:-25}"
}

case $part in
quick)
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  # plan.py warms up (kernels compile, 2 steps) before it times: no separate warm-up here
  step plan-1000 "${PLAN_LIMIT:-380}" $py benchmarks/plan.py --device cuda --samples 1000 --steps 20 --collision both
  # the loop's host work outside MPPI: torch ops per step (each a launch here), positions-only FK
  step loop-ops 90 $py benchmarks/loop_ops.py --device cuda
  step risk-cost 60 $py benchmarks/risk_grid.py --device cuda --parts cost --samples 1000 --horizon 15 --repeat 20
  # the refinement's searches on the GPU against the host (GateConfig.refine_on_device's default)
  step refine 120 $py benchmarks/refine.py --device cuda --steps 40
  ;;
gate)
  # issue 16: the gate's refinement on the GPU (kernels/refine.py) against the host, side by side:
  # its CUDA tests and the replanning rate with MPPI's iteration as a CUDA graph or not
  # (MPPIConfig.graph) and with the next step's MPPI beside the gate or not (RunConfig.speculate);
  # REFINE=host,device adds the host search's rows; gate2: the recorded searches both ways, and
  # a cProfile of the device way's run ($out/gate.prof; read it with pstats)
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  step cuda-tests 240 $py -m pytest -q -x -p no:cacheprovider -k cuda tests/test_refine.py tests/test_gate.py \
    tests/test_mppi.py tests/test_costs.py tests/test_closed_loop.py
  step plan "${PLAN_LIMIT:-400}" $py benchmarks/plan.py --device cuda --samples 1000 --steps 20 --collision both \
    --refine "${REFINE:-device}" --mppi-graph "${MPPI_GRAPH:-off,on}" --speculate "${SPECULATE:-off,on}"
  step loop-ops 90 $py benchmarks/loop_ops.py --device cuda
  ;;
gate2)
  # the rest of issue 16's gate part (one call each): the recorded searches both ways, a cProfile
  step refine 240 $py benchmarks/refine.py --device cuda --steps 40
  step profile 240 $py -m cProfile -o "$out/gate.prof" benchmarks/plan.py --device cuda --samples 1000 --steps 20 \
    --collision both --refine device
  ;;
speed)
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  # warm-up: compiles Warp's and Newton's kernels (minutes on a fresh machine); not timed
  TAIL=3 step warmup 300 $py benchmarks/plan.py --device cuda --samples 1000 --steps 3 --collision both
  step plan-grid 120 $py benchmarks/plan.py --device cuda --samples 1000 --steps 20 --collision both
  step plan-exact 120 $py benchmarks/plan.py --device cuda --samples 1000 --steps 20 --collision both --risk-field exact
  step risk-cost 90 $py benchmarks/risk_grid.py --device cuda --parts cost --samples 1000 --horizon 15 --repeat 20
  step peers 120 $py benchmarks/peers.py --device cuda --samples 1000 --horizon 15 --iterations 50
  step cuda-tests 200 $py -m pytest -q -x -p no:cacheprovider -k cuda tests/test_risk_grid.py tests/test_costs.py \
    tests/test_bounds.py tests/test_falsify.py tests/test_mppi.py tests/test_link_ellipsoids.py
  ;;
rollouts)
  # issue 14: the Newton rollout as one CUDA graph (planner/dynamics/newton.py) against its direct
  # launches, every rollout backend's time at N = 1000, H = 15; run it before Table II's Newton row
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  step cuda-tests 240 $py -m pytest -q -x -p no:cacheprovider -k cuda tests/test_rollout.py
  step rollout 300 $py benchmarks/rollout.py --device cuda --newton --repeat 10
  ;;
fast)
  # issue 16: do MPPI's CUDA graph and speculation (on by default on CUDA since 1858b6e) cost
  # successes? franka_hearts' 10 through-obstacles tasks x ${RUNS:-2} runs at N = 1000, 400 steps:
  # variant `off` (both off) against `fast` (both on, as the defaults now are), one process per
  # (variant, task) unit, ${JOBS:-14} at once; JSON per unit in $RESULTS, all in $out/fast.tar.gz;
  # merge with benchmarks/merge_tasks.py per variant; VARIANTS: a subset
  results=${RESULTS:-/tmp/fast}
  mkdir -p "$results"
  fast_unit() {  # fast_unit VARIANT TASK
    local name="$1-$2" extra=()
    [ -f "$results/$name.json" ] && return 0
    if [ "$1" = fast ]; then extra=(--set mppi.graph=true --set run.speculate=true)
    else extra=(--set mppi.graph=false --set run.speculate=false); fi
    OMP_NUM_THREADS=1 $py benchmarks/tasks.py --scene scenes/franka_hearts.usda --device cuda --through-obstacles \
      --tasks 10 --runs "${RUNS:-2}" --samples 1000 --steps 400 --only "$2" "${extra[@]}" \
      --json "$results/$name.json.part" >"$results/$name.log" 2>&1 && mv "$results/$name.json.part" "$results/$name.json"
  }
  export -f fast_unit
  export results py RUNS
  for only in 0 1 2 3 4 5 6 7 8 9; do for variant in ${VARIANTS:-off fast}; do echo "$variant $only"; done; done |
    timeout "${UNITS_LIMIT:-540}" xargs -P "${JOBS:-14}" -L 1 bash -c 'fast_unit $0 $1'
  echo "exit $? after $SECONDS s; finished units: $(ls "$results"/*.json 2>/dev/null | wc -l)"
  tar czf "$out/fast.tar.gz" -C "$results" .
  for variant in ${VARIANTS:-off fast}; do
    echo "$variant: $(cat "$results"/$variant-*.log 2>/dev/null | grep -c ': reached in') reached, $(cat "$results"/$variant-*.log 2>/dev/null | grep -c ': FAILED') failed"
  done
  ;;
tasks)
  for scene in franka_hearts sphere_radius ur5e_rebar; do
    step "tasks-$scene" "${TASK_LIMIT:-170}" $py benchmarks/tasks.py --scene "scenes/$scene.usda" --device cuda \
      --through-obstacles --tasks 10 --runs "${RUNS:-1}" --samples 1000 --steps 200 --json "$out/tasks-$scene.json"
  done
  ;;
table2)
  # issue 14: a spec's grid (SPEC, default table2) in ${JOBS:-14} shards at once (--shard-pending I/N, one
  # thread each; no Ray on the device), resuming from the committed results file and from what
  # earlier calls on this warm machine left in $RESULTS; every shard's file in $out/SPEC.tar.gz.
  # Back here: riskmppi experiment merge experiments/results/SPEC.jsonl SPEC-*.jsonl (drops a run
  # executed twice, comparing the two).
  # GRIDS="SPEC:JOBS:ARGS;SPEC:JOBS:ARGS" runs several grids' shards side by side instead (one MPS
  # daemon for all; ARGS as TABLE_ARGS, e.g. GRIDS="table2:4:--dynamics newton;table5:10:--dynamics
  # newton"), each grid in /tmp/SPEC and its own $out/SPEC.tar.gz. ARGS are split at spaces (no
  # quotes: --where cost_weights=[5,0.1], not a value with a space in it).
  grids=${GRIDS:-${SPEC:-table2}:${JOBS:-14}:${TABLE_ARGS:-}}
  specs_dir=${SPECS_DIR:-experiments/specs}  # SPECS_DIR: spec files elsewhere (tests/data: a CPU check)
  IFS=';' read -ra entries <<<"$grids"
  for entry in "${entries[@]}"; do  # refused before anything starts
    spec=${entry%%:*} rest=${entry#*:}
    if ! [[ "${rest%%:*}" =~ ^[1-9][0-9]*$ ]] || [ ! -f "$specs_dir/$spec.toml" ]; then
      echo "GRIDS entry '$entry': expected SPEC:JOBS:ARGS with $specs_dir/SPEC.toml and JOBS >= 1" >&2
      exit 2
    fi
  done
  # the card's memory while the shards run (each run holds two MPPIs on CUDA since speculation is
  # on by default there: lower JOBS if this nears the card's total)
  mkdir -p "$out"
  nvidia-smi --query-gpu=memory.used,memory.total --format=csv,noheader,nounits -l 20 >"$out/gpu-memory.log" 2>&1 &
  watcher=$!
  # MPS=1: the shards share the GPU through an MPS daemon (started here, stopped at the end; it
  # changes no setting of the card). Without it the processes are time-sliced: their kernels never
  # run at once, and the Newton rollout's small kernels (one thread per world) then queue behind
  # every other process's: 14 Newton shards on an H200 finished no run in 560 s and 5 took 1.6-2.6 s
  # to optimize a step; under MPS 14 finished 176 runs in 1,541 s (docs/benchmarks.md). Where the
  # daemon is not there or does not start, the shards run without.
  mps=0
  if [ "${MPS:-0}" = 1 ]; then
    export CUDA_MPS_PIPE_DIRECTORY=/tmp/mps-pipe CUDA_MPS_LOG_DIRECTORY=/tmp/mps-log
    mkdir -p "$CUDA_MPS_PIPE_DIRECTORY" "$CUDA_MPS_LOG_DIRECTORY"
    if command -v nvidia-cuda-mps-control >/dev/null && nvidia-cuda-mps-control -d && sleep 1 &&
      $py -c "import torch; torch.zeros(1, device='cuda')" >/dev/null 2>&1; then
      mps=1
      echo "MPS daemon started"
    else
      echo "MPS=1: no MPS daemon here (nvidia-cuda-mps-control missing or failed); the shards run time-sliced"
      echo quit | nvidia-cuda-mps-control >/dev/null 2>&1
      unset CUDA_MPS_PIPE_DIRECTORY CUDA_MPS_LOG_DIRECTORY
    fi
  fi
  # WARMUP=1 (default): one short plan per grid compiles the kernels first. Shards started on a
  # cold Warp cache each compile every module at once: a fresh H200's 14 Newton shards took
  # 270-500 s over their first runs (20 s a step), and the call finished 8 runs against ~50 in the
  # next, warm one. Compiled once, the modules load from Warp's cache (~/.cache/warp) in seconds.
  if [ "${WARMUP:-1}" = 1 ]; then
    for entry in "${entries[@]}"; do
      spec=${entry%%:*} rest=${entry#*:}
      args=${rest#*:}
      [ "$rest" = "${rest%%:*}" ] && args=""
      [ -f "/tmp/warm-$spec" ] && continue
      scene=$($py -c "import sys, tomllib; print(tomllib.load(open(sys.argv[1], 'rb'))['scene'])" "$specs_dir/$spec.toml" 2>/dev/null)
      case $scene in /*) ;; *) [ -f "$specs_dir/$scene" ] && scene=$specs_dir/$scene ;; esac
      dyn=$(echo "$args" | sed -n 's/.*--dynamics[ =]\([^ ,]*\).*/\1/p')
      # benchmarks/warm_kernels.py compiles the hinted modules on every core (wp.force_load), then
      # runs 3 steps; where it fails, a plain 3-step plan compiles them one by one
      echo "warm-up ($(date +%T)): benchmarks/warm_kernels.py $scene --dynamics ${dyn:-rmdesko} --steps 3"
      hints=()  # benchmarks/warm_modules.txt names a Newton loop's modules
      [ "${dyn:-rmdesko}" = newton ] || hints=(--hints /dev/null)
      # KERNELS=FILE: a pack of the CUDA modules compiled where no GPU is (warm_kernels.py --pack),
      # unpacked into Warp's cache first; the log says how many loaded modules it held
      pack=()
      [ -n "${KERNELS:-}" ] && [ -f "$KERNELS" ] && pack=(--unpack "$KERNELS")
      # -u: what it printed survives the timeout (a buffered log was lost whole, 2026-12-24)
      # 400 s: a fresh H200 took 289 s once and was cut off at 300 s the next time (2026-12-24),
      # after which the plain plan below spent 51 s more on what was by then compiled
      if timeout "${WARMUP_LIMIT:-400}" $py -u benchmarks/warm_kernels.py "$scene" --dynamics "${dyn:-rmdesko}" \
        --device "${DEVICE:-cuda}" "${hints[@]}" "${pack[@]}" >"$out/warmup-$spec.log" 2>&1; then
        touch "/tmp/warm-$spec"
      else
        echo "warm_kernels.py exit $? after $SECONDS s; a plain plan instead"
        timeout "${WARMUP_LIMIT:-400}" $py -m planner.cli plan "$scene" --dynamics "${dyn:-rmdesko}" \
          --device "${DEVICE:-cuda}" --steps 3 >>"$out/warmup-$spec.log" 2>&1 && touch "/tmp/warm-$spec"
      fi
      grep -v -e '^Warp ' -e 'Module ' "$out/warmup-$spec.log" | tail -n 3
      echo "warm-up done after $SECONDS s"
    done
  fi
  # END=S: the shards stop S seconds after this script started, warm-up included, less MARGIN
  # (default 25 s, for the tarballs), in place of a fixed TABLE_LIMIT: a call's warm-up takes
  # 30-300 s, and a shard cut off by the call's own limit returns nothing
  limit=${TABLE_LIMIT:-540}
  if [ -n "${END:-}" ]; then
    margin=${MARGIN:-25}  # the first call on a machine also packs its kernel cache (below): 15 s more
    [ -z "${MARGIN:-}" ] && [ ! -f /tmp/kernels-saved ] && [ "${SAVE_KERNELS:-1}" = 1 ] && margin=40
    limit=$((END - SECONDS - margin))
    if [ "$limit" -lt 30 ]; then echo "END=$END: only $limit s left after the warm-up; no shards" >&2; exit 3; fi
    echo "shards get $limit s (END=$END, $SECONDS s gone)"
  fi
  shards=()
  specs=()
  snaps=()
  declare -A stamp_of  # spec -> this call's stamp (its shard files and logs)
  # the distinct run ids in JSON lines on stdin (a line cut off by the time limit is not a run)
  unique_ids='import json, sys
ids = set()
for line in sys.stdin:
    try:
        ids.add(json.loads(line)["id"])
    except (ValueError, KeyError, TypeError):
        pass
print(len(ids))'
  for entry in "${entries[@]}"; do
    spec=${entry%%:*}
    rest=${entry#*:}
    jobs=${rest%%:*}
    args=${rest#*:}
    [ "$rest" = "$jobs" ] && args=""
    results=${RESULTS:-/tmp/$spec}
    [ "${#entries[@]}" -gt 1 ] && results=/tmp/$spec
    mkdir -p "$results"
    specs+=("$spec")
    skip=()  # FRESH=1: rerun what the committed file holds too (a row again at a newer commit, e.g.
    # FRESH=1 TABLE_ARGS="--dynamics rmdesko" RESULTS=/tmp/table2-rerun; keep those shards apart)
    [ -f "experiments/results/$spec.jsonl" ] && [ "${FRESH:-0}" != 1 ] && skip=(--skip "experiments/results/$spec.jsonl")
    # every shard file an earlier call on this warm machine left, not only shard I's own: with
    # another JOBS the grid splits differently (14 then 17 shards reran 26 finished runs). The
    # shards read copies taken now and write files of this call's own: a shard that read a peer's
    # live file once the peer had written to it (its reused copies, a short run) would see other
    # runs pending and deal them otherwise, and two shards would take one run (4 of 84, H200)
    snap=${TMPDIR:-/tmp}/$spec-done-$$
    snaps+=("$snap")
    stamp=$(date +%H%M%S)
    stamp_of[$spec]=$stamp
    mkdir -p "$snap"
    for f in "$results/$spec"-*.jsonl; do
      [ -f "$f" ] || continue
      cp "$f" "$snap/" && skip+=(--skip "$snap/${f##*/}")
      # the runs a call's limit cut off (SIGTERM from timeout; riskmppi experiment notes them):
      # --deadline holds them back where they cannot end in the time left among as many shards
      if [ -f "$f.attempts" ]; then cp "$f.attempts" "$snap/"; fi
    done
    # --deadline: a shard starts a run only where the run is likely to end before the limit (the
    # median wall of recorded runs like it on this card); a run cut off by the limit was lost whole
    # (CHECKPOINTS=0; with checkpoints a run is started while 30 s are left), and such runs took
    # 42 % of the shards' time in a 535 s H200 call (49 runs finished, 5,279 s
    # of their walls against 17 x 535 s). --shard-pending: the shards split the runs still pending
    # (longest expected first, dealt round), not the grid, so none runs dry while others hold
    # long runs; they all read the same copies (above)
    # CHECKPOINTS=1 (default): a run the limit cuts off saves its state at the end of the step in
    # progress (riskmppi experiment --checkpoints) and a later call goes on from there: runs that
    # outlast a call (a failure uses all 400 steps) were lost whole and could never end. A fresh
    # machine starts from the checkpoints the tree carries (experiments/results/checkpoints/SPEC/:
    # copy them there from an earlier machine's $OUT tarball, ./checkpoints/)
    checkpoints=()
    if [ "${CHECKPOINTS:-1}" = 1 ]; then
      if [ ! -d "$results/checkpoints" ] && [ -d "experiments/results/checkpoints/$spec" ]; then
        mkdir -p "$results/checkpoints"
        cp "experiments/results/checkpoints/$spec"/*.pt "$results/checkpoints/" 2>/dev/null
        echo "$spec: $(ls "$results/checkpoints" | wc -l) checkpoints from the tree"
      fi
      # CHECKPOINT_EVERY=0: save only on SIGTERM (a way to rule the periodic saves out if the
      # CUDA faults at the limit of 2026-12-24's calls come back; docs/benchmarks.md)
      checkpoints=(--checkpoints "$results/checkpoints" --checkpoint-every "${CHECKPOINT_EVERY:-10}")
    fi
    echo "$spec: $jobs shards, ${args:-no extra arguments}, results in $results"
    for ((i = 0; i < jobs; i++)); do
      # shellcheck disable=SC2086  # ARGS are words
      OMP_NUM_THREADS=1 timeout "$limit" $py -m planner.cli experiment "$specs_dir/$spec.toml" \
        --device "${DEVICE:-cuda}" --serial --threads 1 --shard-pending "$i/$jobs" --results "$results/$spec-$i-$stamp.jsonl" "${skip[@]}" \
        --deadline "$((limit - 5))" "${checkpoints[@]}" \
        $args >"$results/$spec-$i-$stamp.log" 2>&1 &
      shards+=($!)
    done
  done
  wait "${shards[@]}"
  rm -rf "${snaps[@]}"
  kill "$watcher" 2>/dev/null
  if [ "$mps" = 1 ]; then echo quit | nvidia-cuda-mps-control && echo "MPS daemon stopped"; fi
  echo "GPU memory, most used [MiB]: $(sort -t, -k1 -n "$out/gpu-memory.log" | tail -1)"
  for spec in "${specs[@]}"; do
    results=${RESULTS:-/tmp/$spec}
    [ "${#specs[@]}" -gt 1 ] && results=/tmp/$spec
    runs=$(cat "$results"/*.jsonl 2>/dev/null | $py -c "$unique_ids")
    echo "after $SECONDS s: $runs $spec runs in $results (distinct ids)"
    tail -qn 1 "$results/$spec"-*-"${stamp_of[$spec]}".log  # this call's logs (each call keeps its own)
    tar czf "$out/$spec.tar.gz" -C "$results" .
  done
  # once per machine, after its first shards: every CUDA module this machine compiled (the warm-up's
  # and the shards'), for the next fresh machine's KERNELS (`KERNELS=FILE bash benchmarks/devcarry_repack.sh`)
  if [ ! -f /tmp/kernels-saved ] && [ "${SAVE_KERNELS:-1}" = 1 ]; then
    # no GPU needed to read the cache (and the MPS daemon is gone, its pipe still exported)
    CUDA_VISIBLE_DEVICES="" timeout 60 $py benchmarks/kernel_pack.py save "$out/kernels-cuda.tar.xz" 2>&1 |
      grep -v -e '^Warp ' -e '^   ' && touch /tmp/kernels-saved
  fi
  ;;
units)
  # issue 11: 4 scenes x {integrator, rmdesko} x 10 through-obstacles tasks x ${RUNS:-3} runs, as
  # units of one task each, ${JOBS:-14} processes at once (one thread each); a unit's JSON lands
  # in $RESULTS (kept on the warm machine: a later call skips finished units; a unit cut off by the time
  # limit starts again from its first run), all of them in $out/units.tar.gz; merge them with
  # benchmarks/merge_tasks.py. TASK_ARGS: more tasks.py options for every unit (e.g. "--set
  # gate.refine_budget=1000"; give such a variant its own RESULTS folder)
  results=${RESULTS:-/tmp/units}
  mkdir -p "$results"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
  list=()  # one task per unit (units of 2-5 tasks outlast a call's limit at 400 steps)
  for scene in franka_hearts_narrow franka_hearts ur5e_rebar sphere_radius; do  # the wedging scenes first
    for only in 0 1 2 3 4 5 6 7 8 9; do
      for dyn in integrator rmdesko; do list+=("$scene $dyn $only"); done
    done
  done
  unit() {  # unit SCENE DYNAMICS TASKS
    local name="$1-$2-${3//,/_}"
    [ -f "$results/$name.json" ] && return 0
    OMP_NUM_THREADS=1 $py benchmarks/tasks.py --scene "scenes/$1.usda" --device "$device" --dynamics "$2" \
      --through-obstacles --tasks 10 --runs "${RUNS:-3}" --samples "${SAMPLES:-1000}" --steps "${STEPS:-400}" --only "$3" \
      ${TASK_ARGS:-} --json "$results/$name.json.part" >"$results/$name.log" 2>&1 && mv "$results/$name.json.part" "$results/$name.json"
  }
  export -f unit
  device=${DEVICE:-cuda}
  export results py device RUNS SAMPLES STEPS TASK_ARGS OMP_NUM_THREADS
  printf '%s\n' "${list[@]}" | timeout "${UNITS_LIMIT:-540}" xargs -P "${JOBS:-14}" -L 1 bash -c 'unit $0 $1 $2'
  echo "exit $? after $SECONDS s; finished units: $(ls "$results"/*.json 2>/dev/null | wc -l) of ${#list[@]}"
  tar czf "$out/units.tar.gz" -C "$results" .  # one file: the device tool returns only a few files per call
  for log in "$results"/*.log; do  # per unit: runs reached, failed
    echo "$(basename "$log" .log): $(grep -c ': reached in' "$log") reached, $(grep -c ': FAILED' "$log") failed"
  done
  ;;
*)
  echo "unknown part $part: quick | speed | gate | gate2 | rollouts | fast | tasks | table2 | units" >&2
  exit 2
  ;;
esac
