#!/usr/bin/env bash
# Two footlab replicas on loopback behind nginx on one port (default 8000):
#   deploy/run.sh [PORT]      then open http://127.0.0.1:PORT/ ; Ctrl-C stops all three.
set -euo pipefail
port="${1:-8000}"
here="$(cd "$(dirname "$0")" && pwd)"
prefix="$(mktemp -d)"
mkdir -p "$prefix/tmp"
replicas="server 127.0.0.1:$((port + 1)); server 127.0.0.1:$((port + 2));"
sed -e "s|@PREFIX@|$prefix|g" -e "s|@LISTEN@|127.0.0.1:$port|" -e "s|@REPLICAS@|$replicas|" \
    "$here/nginx.conf" > "$prefix/nginx.conf"
footlab serve --port $((port + 1)) & r1=$!
footlab serve --port $((port + 2)) & r2=$!
trap 'kill $r1 $r2 2>/dev/null; nginx -p "$prefix" -c "$prefix/nginx.conf" -s quit 2>/dev/null' EXIT
nginx -p "$prefix" -c "$prefix/nginx.conf" -g "daemon off;"
