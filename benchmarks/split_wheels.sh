#!/usr/bin/env bash
# Re-split the wheel parts of ../shared/tools/gpu-wheels (.gpuwheels/pNN/part.NN) so that each
# part plus the working tree fits one device run's 64 MiB (the tree travels with every run).
# Prints the carry list of each run, in order. Usage: bash benchmarks/split_wheels.sh [MARGIN_MIB]
set -euo pipefail
cd "$(dirname "$0")/.."
margin=${1:-4}
ls .gpuwheels/p*/part.* >/dev/null 2>&1 || { echo "no .gpuwheels/p*/part.*: run ../shared/tools/gpu-wheels first" >&2; exit 1; }
tree_kib=$(git ls-files -z | xargs -0 du -ck 2>/dev/null | tail -1 | cut -f1)
untracked_kib=$(git ls-files -z --others --exclude-standard | xargs -0 -r du -ck 2>/dev/null | tail -1 | cut -f1)
part_mib=$(( 64 - margin - (tree_kib + ${untracked_kib:-0}) / 1024 - 1 ))
(( part_mib >= 8 )) || { echo "the working tree leaves only ${part_mib} MiB a run" >&2; exit 1; }
cd .gpuwheels
cat p*/part.* > all.tar
rm -rf p[0-9]*
split -b "${part_mib}M" -d all.tar part.
rm all.tar
for f in part.*; do mkdir "p${f#part.}"; mv "$f" "p${f#part.}/"; done
echo "tree $(( (tree_kib + ${untracked_kib:-0}) / 1024 )) MiB; wheel parts of ${part_mib} MiB:"
for d in p*; do echo "  carry [\".gpuwheels/$d\"]  command: mkdir -p /tmp/gw && cp .gpuwheels/$d/* /tmp/gw/"; done
echo "the last one then: cat /tmp/gw/part.* | tar -x -C /tmp/gw && python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site /tmp/gw/whl/*.whl && export PYTHONPATH=/tmp/site:\$PWD"
