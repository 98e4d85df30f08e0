#!/usr/bin/env bash
# Slurm: one learner task on the first node, worker tasks on the others (one srun step per
# worker node), the learner's address passed to the workers. Submit from the project folder
# with the venv active:
#
#   sbatch --nodes=5 scripts/slurm.sbatch --env PongNoFrameskip-v4 --target-return 18
#
# Arguments go to `a3c learner`. WORKERS_PER_NODE (default: the node's CPUs - 1) and PORT
# (default 5555) come from the environment. The learner binds every interface with CURVE keys
# made for the job in $RUN_DIR/keys (RUN_DIR defaults to runs/slurm-$SLURM_JOB_ID).
# SHARDS=S (a3c and pg; default 1) makes the learner S processes (--learner-shards S): the head
# and S-1 shards on the learner's node, one a core, shard i bound to PORT+i (give that node the
# cores: --cpus-per-task or --exclusive). LEARNERS=K (ppo and impala) makes it K data-parallel
# learner processes on the learner's node (--learners K, a GPU each with --device cuda), their
# rendezvous on that node's loopback at PORT+100.
#
# - scancel sends SIGTERM: the learner writes a final checkpoint and stops the workers.
# - The job is requeueable and the learner runs with `--resume auto`: a job requeued (by
#   `scontrol requeue`, a node failure, or itself) starts again in the same run folder and
#   resumes from its newest checkpoint, keeping its keys.
# - Near the time limit Slurm sends the batch shell USR1 (--signal=B:USR1@120): the job requeues
#   itself, as Sample Factory's Slurm scripts do, so a run longer than --time goes on in the
#   next allocation. SELF_REQUEUE=0 turns that off.
# - --no-kill: a worker node lost mid-job ends only its own step; the learner goes on with the
#   workers it has left.
#SBATCH --job-name=a3c
#SBATCH --nodes=3
#SBATCH --ntasks-per-node=1
#SBATCH --time=12:00:00
#SBATCH --signal=B:USR1@120
#SBATCH --requeue
#SBATCH --no-kill
set -euo pipefail

PORT=${PORT:-5555}
PY=${PYTHON:-python3}
RUN_DIR=${RUN_DIR:-runs/slurm-${SLURM_JOB_ID:-local}}
mapfile -t NODES < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
LEARNER=${NODES[0]}
N_WORKER_NODES=$(( ${#NODES[@]} - 1 ))
[ "$N_WORKER_NODES" -ge 1 ] || { echo "slurm.sbatch: needs at least 2 nodes" >&2; exit 1; }
CPUS=${SLURM_CPUS_ON_NODE:-2}
WORKERS_PER_NODE=${WORKERS_PER_NODE:-$(( CPUS > 1 ? CPUS - 1 : 1 ))}
SHARDS=${SHARDS:-1}
N_WORKERS=$(( N_WORKER_NODES * WORKERS_PER_NODE ))

mkdir -p "$RUN_DIR"
# the shards' key pairs (to join the head) follow the workers': worker-<N_WORKERS> ...
"$PY" -m a3c.app.cli keys generate "$RUN_DIR/keys" \
    --workers $(( N_WORKERS + SHARDS - 1 )) >/dev/null
echo "learner on $LEARNER:$PORT, $N_WORKER_NODES worker nodes x $WORKERS_PER_NODE workers"

LEARNERS=${LEARNERS:-1}
SHARD_FLAGS=()
[ "$SHARDS" -le 1 ] || SHARD_FLAGS=(--learner-shards "$SHARDS")
[ "$LEARNERS" -le 1 ] || SHARD_FLAGS+=(--learners "$LEARNERS" \
    --learners-bind "tcp://127.0.0.1:$(( PORT + 100 ))")
srun --nodes=1 --ntasks=1 --nodelist="$LEARNER" \
    "$PY" -m a3c.app.cli learner --bind "tcp://0.0.0.0:$PORT" --keys "$RUN_DIR/keys" \
    --run-dir "$RUN_DIR/run" --resume auto "${SHARD_FLAGS[@]}" "$@" \
    >> "$RUN_DIR/learner.log" 2>&1 &
LEARNER_PID=$!
SHARD_PIDS=()
if [ "$SHARDS" -gt 1 ]; then
  echo "learner shards 1 .. $(( SHARDS - 1 )) on $LEARNER:$(( PORT + 1 )) .."
  srun --nodes=1 --ntasks=1 --nodelist="$LEARNER" --overlap bash -c '
      for i in $(seq 1 $(( '"$SHARDS"' - 1 ))); do
        '"$PY"' -m a3c.app.cli shard --connect "tcp://127.0.0.1:'"$PORT"'" --index "$i" \
            --bind "tcp://0.0.0.0:$(( '"$PORT"' + i ))" --advertise "'"$LEARNER"'" \
            --keys "'"$RUN_DIR"'/keys" --key-name "worker-$(( '"$N_WORKERS"' + i - 1 ))" \
            >> "'"$RUN_DIR"'/shard-$i.log" 2>&1 &
      done
      wait' &
  SHARD_PIDS+=($!)
fi
if [ "$LEARNERS" -gt 1 ]; then
  echo "learner ranks 1 .. $(( LEARNERS - 1 )) on $LEARNER"
  srun --nodes=1 --ntasks=1 --nodelist="$LEARNER" --overlap bash -c '
      for i in $(seq 1 $(( '"$LEARNERS"' - 1 ))); do
        '"$PY"' -m a3c.app.cli rank --connect "tcp://127.0.0.1:$(( '"$PORT"' + 100 ))" \
            --rank "$i" >> "'"$RUN_DIR"'/rank-$i.log" 2>&1 &
      done
      wait' &
  SHARD_PIDS+=($!)
fi

# each worker node runs WORKERS_PER_NODE workers, with key pairs by its place in the node list;
# one step per node, so losing a node ends that node's step only
WORKER_PIDS=()
for n in $(seq 1 "$N_WORKER_NODES"); do
  first=$(( (n - 1) * WORKERS_PER_NODE ))
  srun --nodes=1 --ntasks=1 --nodelist="${NODES[$n]}" bash -c '
      for i in $(seq 0 $(( '"$WORKERS_PER_NODE"' - 1 ))); do
        k=$(( '"$first"' + i ))
        '"$PY"' -m a3c.app.cli worker --connect "tcp://'"$LEARNER"':'"$PORT"'" \
            --keys "'"$RUN_DIR"'/keys" --key-name "worker-$k" --index "$k" \
            >> "'"$RUN_DIR"'/worker-$k.log" 2>&1 &
      done
      wait' &
  WORKER_PIDS+=($!)
done

stop_all() {
  kill -TERM "$LEARNER_PID" 2>/dev/null || true
  wait "$LEARNER_PID" || true
  kill -TERM "${WORKER_PIDS[@]}" "${SHARD_PIDS[@]}" 2>/dev/null || true
}
requeue_self() {
  echo "time limit near: requeueing job $SLURM_JOB_ID (the run resumes from $RUN_DIR/run)"
  scontrol requeue "$SLURM_JOB_ID"
}
trap 'stop_all' TERM INT
if [ "${SELF_REQUEUE:-1}" = 1 ]; then trap 'requeue_self' USR1; else trap 'stop_all' USR1; fi

# `wait` returns early when a trapped signal arrives: keep waiting for the learner itself
status=0
while true; do
  wait "$LEARNER_PID" && status=0 || status=$?
  kill -0 "$LEARNER_PID" 2>/dev/null || break
done
kill -TERM "${WORKER_PIDS[@]}" "${SHARD_PIDS[@]}" 2>/dev/null || true
wait || true
echo "learner exited with $status; run folder $RUN_DIR/run (restart ${SLURM_RESTART_COUNT:-0})"
exit "$status"
