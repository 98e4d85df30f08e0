#!/usr/bin/env bash
# A simulated cluster on one machine: network namespaces as hosts, joined by veth pairs to a
# bridge that lives in its own namespace, so no traffic touches the machine's own network.
#
#   scripts/netns_cluster.sh up [--hosts N] [--rate 100mbit] [--prefix a3c]
#   scripts/netns_cluster.sh exec HOST CMD...     # run CMD inside host HOST (0 .. N-1)
#   scripts/netns_cluster.sh ip HOST              # the address of HOST
#   scripts/netns_cluster.sh down [--prefix a3c]  # remove every namespace and link it made
#
# Host i is namespace <prefix>-h<i> with address 10.77.0.<i+1>/24 on eth0; the bridge is in
# <prefix>-hub. --rate limits each host's egress with a tbf qdisc (these kernels have no
# netem: delay, jitter and cut connections come from scripts/tcp_proxy.py). Needs root and
# iproute2.
set -euo pipefail

PREFIX=${A3C_NETNS_PREFIX:-a3c}
HOSTS=3
RATE=""

die() { echo "netns_cluster: $*" >&2; exit 1; }

parse() {
  while [ $# -gt 0 ]; do
    case "$1" in
      --hosts) HOSTS=$2; shift 2 ;;
      --rate) RATE=$2; shift 2 ;;
      --prefix) PREFIX=$2; shift 2 ;;
      *) die "unknown option $1" ;;
    esac
  done
}

hub() { echo "$PREFIX-hub"; }
host() { echo "$PREFIX-h$1"; }
addr() { echo "10.77.0.$(( $1 + 1 ))"; }

up() {
  parse "$@"
  [ "$(id -u)" -eq 0 ] || die "needs root"
  command -v ip >/dev/null || die "needs iproute2 (apt-get install iproute2)"
  down_quiet
  ip netns add "$(hub)"
  ip -n "$(hub)" link add br0 type bridge
  ip -n "$(hub)" link set br0 up
  ip -n "$(hub)" link set lo up
  for i in $(seq 0 $(( HOSTS - 1 ))); do
    local ns; ns=$(host "$i")
    ip netns add "$ns"
    ip -n "$ns" link set lo up
    # the pair is made inside the hub; one end then moves into the host as eth0
    ip -n "$(hub)" link add "v$i" type veth peer name "e$i"
    ip -n "$(hub)" link set "e$i" netns "$ns"
    ip -n "$ns" link set "e$i" name eth0
    ip -n "$(hub)" link set "v$i" master br0
    ip -n "$(hub)" link set "v$i" up
    ip -n "$ns" addr add "$(addr "$i")/24" dev eth0
    ip -n "$ns" link set eth0 up
    if [ -n "$RATE" ]; then
      ip netns exec "$ns" tc qdisc add dev eth0 root tbf rate "$RATE" burst 64kb latency 400ms
    fi
  done
  echo "cluster up: $HOSTS hosts ($(addr 0) .. $(addr $(( HOSTS - 1 ))))${RATE:+, $RATE each}"
}

down_quiet() {
  for ns in $(ip netns list 2>/dev/null | awk '{print $1}' | grep -E "^$PREFIX-(hub|h[0-9]+)$" || true); do
    ip netns pids "$ns" 2>/dev/null | xargs -r kill -9 2>/dev/null || true
    ip netns del "$ns"
  done
}

cmd=${1:-}
[ -n "$cmd" ] || die "usage: $0 up|down|exec|ip ..."
shift
case "$cmd" in
  up) up "$@" ;;
  down) parse "$@"; down_quiet; echo "cluster down" ;;
  exec) i=$1; shift; exec ip netns exec "$(host "$i")" "$@" ;;
  ip) addr "$1" ;;
  *) die "unknown command $cmd (up, down, exec, ip)" ;;
esac
