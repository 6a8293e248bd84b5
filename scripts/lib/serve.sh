# Shared by the scripts that start a local `wysiwyd serve` (soak.sh,
# overload.sh): source it, do not run it.

# A free loopback TCP port.
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

# Waits up to 120 s for the server PID ($1) to report ready on HTTP port $2;
# prints its log ($3) and fails if it exits first.
wait_ready() {
  local pid=$1 http=$2 log=$3
  for _ in $(seq 1 240); do
    curl -sf "http://127.0.0.1:$http/health/ready" >/dev/null && return 0
    kill -0 "$pid" 2>/dev/null || { cat "$log"; return 1; }
    sleep 0.5
  done
  echo "the server on port $http was not ready after 120 s" >&2
  return 1
}
