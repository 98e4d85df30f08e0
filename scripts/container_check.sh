#!/usr/bin/env bash
# Build the Containerfile's image and show that a killed container resumes its run.
#
#   sudo scripts/container_check.sh [--rebuild-base] [--keep]
#
# Where no registry can be pulled from, the base comes from Debian's packages: debootstrap
# (bookworm, minbase, with python3 and venv) imported into podman as localhost/a3c-debian-base
# (kept for the next check; --rebuild-base makes it again). The image is built on it with the
# CPU build of torch from /opt/wheels when that folder holds one (else the Containerfile's
# TORCH_INDEX). Then a CartPole run starts in a container with --restart unless-stopped and its
# run folder on a host folder; once it has checkpoints, its process is SIGKILLed from the host
# (a crash: podman kill and podman stop would not trigger the restart policy); the restarted
# container must resume from the newest checkpoint and finish the run. It prints each step's
# seconds. Needs root, podman and debootstrap (apt-get install podman debootstrap; runc where
# crun cannot run here).
set -euo pipefail

HERE=$(cd "$(dirname "$0")/.." && pwd)
BASE=localhost/a3c-debian-base
IMAGE=localhost/a3c-zmq:check
NAME=a3c-container-check
WORK=${A3C_CONTAINER_DIR:-/tmp/a3c-container-check}
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
STEPS=400000
REBUILD=0
KEEP=0

die() { echo "container_check: $*" >&2; exit 1; }
say() { echo "container_check [$(( $(date +%s) - T0 ))s]: $*"; }

while [ $# -gt 0 ]; do
  case "$1" in
    --rebuild-base) REBUILD=1; shift ;;
    --keep) KEEP=1; shift ;;
    *) die "unknown option $1" ;;
  esac
done
[ "$(id -u)" -eq 0 ] || die "needs root"
for c in podman debootstrap; do
  command -v "$c" >/dev/null || die "needs $c (apt-get install podman debootstrap)"
done
T0=$(date +%s)
# crun refuses cgroups in hybrid mode (v1 with a v2 mount beside, as on these machines): runc
# takes them. The limits stay under the ones this shell may set (podman's default nofile is
# above many sandboxes' hard limit).
PODMAN=(podman)
command -v runc >/dev/null && PODMAN+=(--runtime "$(command -v runc)")
LIMITS=(--ulimit nofile=1024:4096 --ulimit nproc=4096:4096)

cleanup() {
  podman rm -f "$NAME" >/dev/null 2>&1 || true
  [ "$KEEP" = 1 ] || rm -rf "$WORK/runs"
}
trap cleanup EXIT
mkdir -p "$WORK"
podman rm -f "$NAME" >/dev/null 2>&1 || true

# 1. the base image, from Debian's packages
if [ "$REBUILD" = 1 ] || ! podman image exists "$BASE"; then
  t=$(date +%s)
  rm -rf "$WORK/rootfs"
  debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
    bookworm "$WORK/rootfs" "$MIRROR" > "$WORK/debootstrap.log" 2>&1 \
    || { tail -5 "$WORK/debootstrap.log" >&2; die "debootstrap failed"; }
  rm -rf "$WORK/rootfs/var/cache/apt/archives/"*.deb
  tar -C "$WORK/rootfs" -c . | podman import --change 'CMD ["/bin/bash"]' - "$BASE" >/dev/null
  rm -rf "$WORK/rootfs"
  say "base image $BASE from debootstrap in $(( $(date +%s) - t ))s"
else
  say "base image $BASE exists (--rebuild-base makes it again)"
fi

# 2. the image
t=$(date +%s)
build=("${PODMAN[@]}" build "${LIMITS[@]}" --network host -f "$HERE/Containerfile" -t "$IMAGE" --build-arg "BASE=$BASE")
if ls /opt/wheels/torch-*+cpu-*.whl >/dev/null 2>&1; then
  build+=(-v /opt/wheels:/opt/wheels:ro --build-arg FIND_LINKS=/opt/wheels
          --build-arg TORCH_INDEX=https://pypi.org/simple)
fi
# this machine's CA bundle (the one its pip trusts), for a TLS proxy between it and the
# registries that Debian's bundle in the image would not trust
cert=${PIP_CERT:-/etc/ssl/certs/ca-certificates.crt}
if [ -f "$cert" ]; then
  build+=(-v "$cert:/etc/a3c-host-ca.crt:ro" --build-arg CA_CERT=/etc/a3c-host-ca.crt)
fi
"${build[@]}" "$HERE" > "$WORK/build.log" 2>&1 || { tail -20 "$WORK/build.log" >&2; die "build failed"; }
say "image $IMAGE built in $(( $(date +%s) - t ))s ($(podman image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1/1e6}'))"

# 3. a run in a container with a restart policy, its run folder on the host
rm -rf "$WORK/runs"
mkdir -p "$WORK/runs"
t=$(date +%s)
"${PODMAN[@]}" run -d --name "$NAME" --restart unless-stopped "${LIMITS[@]}" --network none -v "$WORK/runs:/runs" \
  "$IMAGE" launch --workers 1 --env CartPole-v1 --target-return none --total-steps "$STEPS" \
  --checkpoint-every 1 --run-dir /runs/job --resume auto --plain >/dev/null
index=$WORK/runs/job/checkpoints/index.json
until [ -f "$index" ] && [ "$(grep -c '"file"' "$index")" -ge 2 ]; do
  [ $(( $(date +%s) - t )) -lt 180 ] || { podman logs "$NAME" | tail -20 >&2; die "no checkpoints after 180s"; }
  sleep 0.5
done
say "container running; two checkpoints after $(( $(date +%s) - t ))s"

# 4. a crash: SIGKILL the container's process from the host
pid=$(podman inspect -f '{{.State.Pid}}' "$NAME")
kill -9 "$pid"
killed=$(date +%s)
say "killed the container's process (pid $pid on the host)"
until [ "$(podman inspect -f '{{.RestartCount}}' "$NAME" 2>/dev/null || echo 0)" -ge 1 ]; do
  [ $(( $(date +%s) - killed )) -lt 60 ] || die "the container was not restarted within 60s"
  sleep 0.2
done
say "restarted by podman (restart policy) after $(( $(date +%s) - killed ))s"
until [ -f "$WORK/runs/job/summary.json" ]; do
  [ $(( $(date +%s) - killed )) -lt 300 ] || { podman logs "$NAME" | tail -20 >&2; die "the restarted run did not finish"; }
  sleep 0.5
done
python3 - "$WORK/runs/job/summary.json" "$STEPS" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
ok = bool(s["resumed_from"]) and s["env_steps"] >= int(sys.argv[2])
print(f"container_check: summary: resumed_from={s['resumed_from']} env_steps={s['env_steps']:,} "
      f"updates={s['updates']:,} stop_reason={s['stop_reason']}")
sys.exit(0 if ok else 1)
EOF
say "the restarted container resumed the run and finished it: ok"
