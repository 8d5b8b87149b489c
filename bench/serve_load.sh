#!/bin/sh
# Load test of `gfems serve` on loopback, bounded: starts the service on a free port with
# a fresh state directory, replays the day against `gfems run`'s journal (the largest
# difference), then `gfems bench serve` sends the day's dispatch requests open loop at
# 1, 10 and 100 per second (at most --max-seconds of sending per rate, the day's 144
# requests at most), and stops the service. Every step ends by itself.
#
#   sh bench/serve_load.sh [extra day arguments, e.g. --limit sequence]
#
# Uses target/release/gfems (cargo build --release first).
set -eu
cd "$(dirname "$0")/.."
bin=target/release/gfems
tmp=$(mktemp -d)
trap 'kill "$pid" 2>/dev/null || true; rm -rf "$tmp"' EXIT
"$bin" serve "$@" --listen 127.0.0.1:0 --state-dir "$tmp/state" >"$tmp/serve.out" 2>"$tmp/serve.err" &
pid=$!
i=0
until grep -q 'listening on' "$tmp/serve.out" 2>/dev/null; do
    i=$((i + 1))
    if [ "$i" -gt 1200 ] || ! kill -0 "$pid" 2>/dev/null; then
        cat "$tmp/serve.err" >&2
        echo "serve did not start" >&2
        exit 1
    fi
    sleep 0.1
done
url=$(sed -n 's/.*listening on //p' "$tmp/serve.out")
echo "service at $url"
"$bin" run "$@" --out "$tmp/run" >/dev/null 2>&1
timeout 600 "$bin" replay "$@" --url "$url" --compare "$tmp/run/journal.jsonl"
timeout 900 "$bin" bench serve "$@" --url "$url" --rates 1,10,100 --max-seconds 30
