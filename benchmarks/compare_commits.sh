#!/usr/bin/env bash
# Attack-training throughput of two commits, alternated in one run (old new old new ...), so that both see
# the same machine: each commit is checked out in a temporary git worktree and runs its own
# benchmarks/throughput.py with the same arguments.
#   benchmarks/compare_commits.sh OLD NEW [ROUNDS] -- [throughput.py arguments]
#   benchmarks/compare_commits.sh ed1c256 HEAD 2 -- --tasks hopper --rounds 1 --pc-updates 0 --only raw sa-rl pc
set -euo pipefail
usage() { echo "usage: $0 OLD NEW [ROUNDS] -- [throughput.py arguments]" >&2; exit 2; }
[ $# -ge 2 ] || usage
old=$1 new=$2; shift 2
rounds=2
if [ $# -gt 0 ] && [ "$1" != "--" ]; then rounds=$1; shift; fi
[ $# -gt 0 ] && { [ "$1" = "--" ] || usage; shift; }
repo=$(git rev-parse --show-toplevel)
tmp=$(mktemp -d)
trap 'for c in old new; do git -C "$repo" worktree remove --force "$tmp/$c" 2>/dev/null || true; done; rm -rf "$tmp"' EXIT
for c in old new; do
  rev=$([ $c = old ] && echo "$old" || echo "$new")
  git -C "$repo" rev-parse --verify -q "$rev^{commit}" >/dev/null || { echo "error: $rev is not a commit" >&2; exit 2; }
  git -C "$repo" worktree add -q --detach "$tmp/$c" "$rev"
done
for ((i = 1; i <= rounds; i++)); do
  for c in old new; do
    echo "=== $c ($( [ $c = old ] && echo "$old" || echo "$new")) round $i"
    (cd "$tmp/$c" && PYTHONPATH="$tmp/$c/src" python benchmarks/throughput.py "$@" | grep "round 1/1\|round .*/")
  done
done
