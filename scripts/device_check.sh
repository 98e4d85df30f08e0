#!/usr/bin/env bash
# The prepared GPU check: what a GPU machine (1 GPU, 16 cores) measures in at most 9 minutes.
#
#   scripts/device_check.sh --wheels      here, with the package registries: the wheels that a
#                                         GPU machine's Python 3.12 lacks, into .whl/
#   scripts/device_check.sh [REPORT]      there: the checks, one report file (default:
#                                         $OUT/device_check.txt, else ./device_check.txt)
#
# The checks, in order, each line of the report stamped with the seconds since the start:
#   1. the GPU learner (--device cuda) on PongNoFrameskip-v4 with 15 workers, ppo then impala,
#      MINUTES each (2): env steps/s, updates/s, the return window, from each summary.json;
#   2. the parameter server's ceiling with that learner (scripts/bench_scaling.py ceiling
#      --json: gradients/s and the learner's CPU ms per gradient, --apply-batch 1 and auto),
#      then with 1, 2 and 4 learner shards (--learner-shards; shards apply on the CPU, so
#      these cells' learners are CPU processes, on 16 cores the wall rates are fair too);
#   3. A3C on CartPole-v1 to 475 with 1, 4, 8 and 15 workers (bench_scaling.py scaling --json).
# Environment: DEVICE (cuda; cpu for a dry run here), MINUTES (2), WORKERS (15), SCALING
# (1,4,8,15), PYTHON
# (python3). Where .whl/ holds wheels they are installed into /tmp/site first (no network).
set -uo pipefail

HERE=$(cd "$(dirname "$0")/.." && pwd)
DEVICE=${DEVICE:-cuda}
MINUTES=${MINUTES:-2}
WORKERS=${WORKERS:-15}
SCALING=${SCALING:-1,4,8,15}
PYTHON=${PYTHON:-python3}
T0=$(date +%s)

if [ "${1:-}" = "--wheels" ]; then
  # gymnasium, pyzmq, ale-py (and what they need) are not in the GPU image's package list
  mkdir -p "$HERE/.whl"
  exec "$PYTHON" -m pip download --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 -d "$HERE/.whl" \
    "gymnasium==1.2.*" farama-notifications "pyzmq>=25" "ale-py>=0.9"
fi

REPORT=${1:-${OUT:-.}/device_check.txt}
: > "$REPORT" || { echo "device_check: cannot write $REPORT" >&2; exit 2; }
say() { echo "[$(( $(date +%s) - T0 ))s] $*" | tee -a "$REPORT"; }

if compgen -G "$HERE/.whl/*.whl" >/dev/null; then
  "$PYTHON" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target /tmp/site "$HERE"/.whl/*.whl || { say "the wheels in .whl/ did not install"; exit 2; }
  export PYTHONPATH=/tmp/site:$HERE
else
  export PYTHONPATH=$HERE${PYTHONPATH:+:$PYTHONPATH}
fi
export PYTHONUNBUFFERED=1 PYTHONWARNINGS=ignore
cd "$HERE" || exit 2

if ! "$PYTHON" - "$DEVICE" >>"$REPORT" 2>&1 <<'EOF'
import sys
import ale_py, gymnasium, torch, zmq  # noqa: F401  (every check needs them)
device = sys.argv[1]
if device == "cuda" and not torch.cuda.is_available():
    sys.exit("torch sees no GPU")
name = torch.cuda.get_device_name(0) if device == "cuda" else "cpu"
print(f"python {sys.version.split()[0]}, torch {torch.__version__}, learner on {name}")
EOF
then
  say "device_check: the machine cannot run the checks (its last line above says why)"
  exit 2
fi
say "$(nproc) cores; DEVICE=$DEVICE MINUTES=$MINUTES WORKERS=$WORKERS SCALING=$SCALING"

RUNS=$(mktemp -d)
SECONDS_EACH=$("$PYTHON" -c "print(int(float('$MINUTES') * 60))")
for algo in ppo impala; do
  say "1. $algo on PongNoFrameskip-v4, $WORKERS workers, learner --device $DEVICE, ${SECONDS_EACH}s"
  "$PYTHON" -m a3c.app.cli launch --plain --env PongNoFrameskip-v4 --algo "$algo" \
    --workers "$WORKERS" --device "$DEVICE" --time-limit "$SECONDS_EACH" \
    --target-return none --eval-episodes 0 --bind "tcp://127.0.0.1:*" \
    --run-dir "$RUNS/$algo" > "$RUNS/$algo.log" 2>&1
  rc=$?
  tail -n 3 "$RUNS/$algo.log" >> "$REPORT"
  "$PYTHON" - "$RUNS/$algo/summary.json" "$algo" "$rc" <<'EOF' | tee -a "$REPORT"
import json, sys
path, algo, rc = sys.argv[1:]
try:
    s = json.load(open(path))
except OSError:
    sys.exit(print(f"   {algo}: no summary (launch exit {rc})"))
wall = s["wall_s"] or 1
print(f"   {algo}: exit {rc}, {s['env_steps']:,} env steps in {wall:.0f}s = "
      f"{s['env_steps'] / wall:,.0f} env steps/s ({4 * s['env_steps'] / wall:,.0f} frames/s), "
      f"{s['updates'] / wall:.1f} updates/s, return window {s.get('return_window')}")
EOF
done

say "2. the ceiling: one learner on $DEVICE, synthetic senders replaying a Pong gradient"
"$PYTHON" scripts/bench_scaling.py ceiling --json --device "$DEVICE" --dtypes float32 \
  --apply-batch 1,auto --senders 8 --seconds 15 --worker-seconds 0 2>>"$RUNS/ceiling.err" \
  | tee -a "$REPORT"
say "   the same with 1, 2 and 4 learner shards (CPU learners, --apply-batch auto)"
"$PYTHON" scripts/bench_scaling.py ceiling --json --shards 1,2,4 --dtypes float32 \
  --apply-batch auto --senders 8 --seconds 10 --worker-seconds 0 2>>"$RUNS/ceiling.err" \
  | tee -a "$REPORT"

say "3. A3C on CartPole-v1 to 475, workers $SCALING (learner on $DEVICE)"
"$PYTHON" scripts/bench_scaling.py scaling --json --env CartPole-v1 --workers "$SCALING" \
  --device "$DEVICE" 2>>"$RUNS/scaling.err" | tee -a "$REPORT"

say "done; the report: $REPORT"
