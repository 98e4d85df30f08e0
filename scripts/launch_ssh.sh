#!/usr/bin/env bash
# Multi-host launch over ssh: the learner on the first host, K workers on each other host,
# CURVE keys made here and copied out, logs gathered per host, one command to stop it all.
#
#   scripts/launch_ssh.sh start --hosts a,b,c [--workers K] [--port 5555] [--dir ~/a3c-run] \
#       [--python python3] [--connect-host NAME] [--shards S | --learners L] [-- LEARNER FLAGS...]
#   scripts/launch_ssh.sh start --hostfile hosts.txt ...     # one host per line, # comments
#   scripts/launch_ssh.sh status --hosts a,b,c [--dir ...]
#   scripts/launch_ssh.sh logs --hosts a,b,c [--dir ...] [--into logs/]   # gather logs
#   scripts/launch_ssh.sh stop --hosts a,b,c [--dir ...]     # SIGTERM: final checkpoint
#
# Every host needs the project installed (`a3c` importable by --python) and passwordless
# ssh from here. The learner binds tcp://0.0.0.0:PORT with CURVE: only the generated worker
# keys are admitted. Learner flags after `--` (e.g. --env, --algo, --target-return) go to
# `a3c learner`; workers need nothing but the address and their key (--connect-host: the
# learner's name on the network the workers use, when it is not its ssh name). Each host keeps
# DIR/keys, DIR/logs/<host>-<role>.log and DIR/<role>.pid. --shards S (a3c and pg): the
# learner is S processes (--learner-shards S), the head and S-1 shards, all on the learner's
# host, one a core, shard i bound to PORT+i and reached at --connect-host (each with the
# learner's keys for the workers and a pair of its own to join the head; the head tells the
# workers where they are). --learners L (ppo and impala): L data-parallel learner processes
# (--learners L) on the learner's host, their rendezvous on its loopback at PORT+100. SSH and
# SCP may be overridden
# with the A3C_SSH and A3C_SCP environment variables (the tests run hosts as local shells).
set -euo pipefail

SSH=${A3C_SSH:-ssh -o BatchMode=yes}
SCP=${A3C_SCP:-scp -q -o BatchMode=yes}
HOSTS=()
WORKERS=2
PORT=5555
DIR='a3c-run'
PY=python3
INTO=logs
CONNECT=""
SHARDS=1
LEARNERS=1
EXTRA=()

die() { echo "launch_ssh: $*" >&2; exit 1; }

cmd=${1:-}; [ -n "$cmd" ] || die "usage: $0 start|status|logs|stop --hosts a,b,c ..."; shift
while [ $# -gt 0 ]; do
  case "$1" in
    --hosts) IFS=, read -r -a HOSTS <<< "$2"; shift 2 ;;
    --hostfile) mapfile -t HOSTS < <(sed -e 's/#.*//' -e '/^[[:space:]]*$/d' "$2"); shift 2 ;;
    --workers) WORKERS=$2; shift 2 ;;
    --port) PORT=$2; shift 2 ;;
    --dir) DIR=$2; shift 2 ;;
    --python) PY=$2; shift 2 ;;
    --into) INTO=$2; shift 2 ;;
    --connect-host) CONNECT=$2; shift 2 ;;
    --shards) SHARDS=$2; shift 2 ;;
    --learners) LEARNERS=$2; shift 2 ;;
    --) shift; EXTRA=("$@"); break ;;
    *) die "unknown option $1" ;;
  esac
done
[ ${#HOSTS[@]} -ge 1 ] || die "give --hosts a,b,c or --hostfile FILE"
LEARNER=${HOSTS[0]}
CONNECT=${CONNECT:-$LEARNER}  # the learner's name as the workers reach it
WORKER_HOSTS=("${HOSTS[@]:1}")
[ "$cmd" != start ] || [ ${#WORKER_HOSTS[@]} -ge 1 ] || die "need at least two hosts"

on() { local h=$1; shift; $SSH "$h" "$*"; }
q() { printf '%q ' "$@"; }

start() {
  local keys; keys=$(mktemp -d)
  local nworkers=$(( ${#WORKER_HOSTS[@]} * WORKERS ))
  # the shards' pairs follow the workers': worker-<nworkers> .. worker-<nworkers + SHARDS - 2>
  "$PY" -m a3c.app.cli keys generate "$keys" --workers $(( nworkers + SHARDS - 1 )) >/dev/null
  on "$LEARNER" "mkdir -p $DIR/keys/allowed $DIR/keys/workers $DIR/logs"
  $SCP "$keys/learner.key" "$keys/learner.key_secret" "$LEARNER:$DIR/keys/"
  $SCP "$keys"/allowed/* "$LEARNER:$DIR/keys/allowed/"
  local shard_flags=()
  [ "$SHARDS" -le 1 ] || shard_flags=(--learner-shards "$SHARDS")
  [ "$LEARNERS" -le 1 ] || shard_flags+=(--learners "$LEARNERS" \
      --learners-bind "tcp://127.0.0.1:$(( PORT + 100 ))")
  on "$LEARNER" "cd $DIR && nohup $PY -m a3c.app.cli learner --bind tcp://0.0.0.0:$PORT \
      --keys keys --run-dir run $(q "${shard_flags[@]}" "${EXTRA[@]}") \
      > logs/$LEARNER-learner.log 2>&1 & echo \$! > learner.pid"
  echo "learner on $LEARNER:$PORT"
  for i in $(seq 1 $(( SHARDS - 1 ))); do
    local pair="worker-$(( nworkers + i - 1 ))"
    $SCP "$keys/workers/$pair.key" "$keys/workers/$pair.key_secret" "$LEARNER:$DIR/keys/workers/"
    on "$LEARNER" "cd $DIR && nohup $PY -m a3c.app.cli shard --connect tcp://127.0.0.1:$PORT \
        --index $i --bind tcp://0.0.0.0:$(( PORT + i )) --advertise $CONNECT --keys keys \
        --key-name $pair > logs/$LEARNER-shard-$i.log 2>&1 & echo \$! >> shard.pid"
    echo "learner shard $i on $LEARNER:$(( PORT + i ))"
  done
  for i in $(seq 1 $(( LEARNERS - 1 ))); do
    on "$LEARNER" "cd $DIR && nohup $PY -m a3c.app.cli rank \
        --connect tcp://127.0.0.1:$(( PORT + 100 )) --rank $i > logs/$LEARNER-rank-$i.log 2>&1 & \
        echo \$! >> shard.pid"
    echo "learner rank $i on $LEARNER"
  done
  local slot=0
  for h in "${WORKER_HOSTS[@]}"; do
    on "$h" "mkdir -p $DIR/keys/workers $DIR/logs"
    $SCP "$keys/learner.key" "$h:$DIR/keys/"
    local pids=""
    for _ in $(seq 1 "$WORKERS"); do
      $SCP "$keys/workers/worker-$slot.key" "$keys/workers/worker-$slot.key_secret" \
        "$h:$DIR/keys/workers/"
      on "$h" "cd $DIR && nohup $PY -m a3c.app.cli worker --connect tcp://$CONNECT:$PORT \
          --keys keys --key-name worker-$slot --index $slot \
          > logs/$h-worker-$slot.log 2>&1 & echo \$! >> worker.pid"
      slot=$(( slot + 1 ))
    done
    echo "$WORKERS workers on $h"
  done
  rm -rf "$keys"
}

status() {
  for h in "${HOSTS[@]}"; do
    echo "== $h"
    on "$h" "cd $DIR 2>/dev/null && for f in *.pid; do [ -f \$f ] || continue; \
      for p in \$(cat \$f); do if kill -0 \$p 2>/dev/null; then echo \"\$f \$p running\"; \
      else echo \"\$f \$p exited\"; fi; done; done" || true
  done
}

logs() {
  mkdir -p "$INTO"
  for h in "${HOSTS[@]}"; do
    mkdir -p "$INTO/$h"
    $SCP "$h:$DIR/logs/*" "$INTO/$h/" || echo "no logs on $h"
  done
  echo "logs in $INTO/<host>/"
}

stop() {
  # the learner first: it checkpoints and tells the workers to stop; then any worker left
  on "$LEARNER" "cd $DIR && [ -f learner.pid ] && kill -TERM \$(cat learner.pid) 2>/dev/null; \
    for i in \$(seq 50); do kill -0 \$(cat learner.pid) 2>/dev/null || break; sleep 0.2; done; \
    rm -f learner.pid" || true
  # the head tells its shards to stop; any left (a head that was killed) are stopped here
  on "$LEARNER" "cd $DIR && [ -f shard.pid ] && kill -TERM \$(cat shard.pid) 2>/dev/null; \
    rm -f shard.pid" || true
  for h in "${WORKER_HOSTS[@]}"; do
    on "$h" "cd $DIR && [ -f worker.pid ] && kill -TERM \$(cat worker.pid) 2>/dev/null; \
      rm -f worker.pid" || true
  done
  echo "stopped"
}

case "$cmd" in
  start) start ;;
  status) status ;;
  logs) logs ;;
  stop) stop ;;
  *) die "unknown command $cmd (start, status, logs, stop)" ;;
esac
