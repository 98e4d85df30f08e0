#!/usr/bin/env bash
# Slurm: one learner task on the first node, worker tasks on the others (srun), the learner's
# address passed to the workers. Submit from the project folder with the venv active:
#
#   sbatch --nodes=5 scripts/slurm.sbatch --env PongNoFrameskip-v4 --target-return 18
#
# Arguments go to `a3c learner`. WORKERS_PER_NODE (default: the node's CPUs - 1) and PORT
# (default 5555) come from the environment. The learner binds every interface with CURVE keys
# made for the job in $RUN_DIR/keys (RUN_DIR defaults to runs/slurm-$SLURM_JOB_ID); scancel
# sends SIGTERM, on which the learner writes a final checkpoint and stops the workers.
#SBATCH --job-name=a3c
#SBATCH --nodes=3
#SBATCH --ntasks-per-node=1
#SBATCH --time=12:00:00
#SBATCH --signal=TERM@60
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

mkdir -p "$RUN_DIR"
"$PY" -m a3c.cli keys generate "$RUN_DIR/keys" \
    --workers $(( N_WORKER_NODES * WORKERS_PER_NODE )) >/dev/null
echo "learner on $LEARNER:$PORT, $N_WORKER_NODES worker nodes x $WORKERS_PER_NODE workers"

srun --nodes=1 --ntasks=1 --nodelist="$LEARNER" \
    "$PY" -m a3c.cli learner --bind "tcp://0.0.0.0:$PORT" --keys "$RUN_DIR/keys" \
    --run-dir "$RUN_DIR/run" "$@" > "$RUN_DIR/learner.log" 2>&1 &
LEARNER_PID=$!

# each worker node runs WORKERS_PER_NODE workers, with key pairs by its task rank
srun --nodes="$N_WORKER_NODES" --ntasks="$N_WORKER_NODES" --ntasks-per-node=1 \
    --exclude="$LEARNER" bash -c '
      first=$(( SLURM_PROCID * '"$WORKERS_PER_NODE"' ))
      for i in $(seq 0 $(( '"$WORKERS_PER_NODE"' - 1 ))); do
        k=$(( first + i ))
        '"$PY"' -m a3c.cli worker --connect "tcp://'"$LEARNER"':'"$PORT"'" \
            --keys "'"$RUN_DIR"'/keys" --key-name "worker-$k" --index "$k" \
            > "'"$RUN_DIR"'/worker-$k.log" 2>&1 &
      done
      wait' &
WORKERS_PID=$!

trap 'kill -TERM $LEARNER_PID 2>/dev/null; wait $LEARNER_PID; kill -TERM $WORKERS_PID 2>/dev/null' TERM INT
wait "$LEARNER_PID"
status=$?
wait "$WORKERS_PID" || true
echo "learner exited with $status; run folder $RUN_DIR/run"
exit "$status"
