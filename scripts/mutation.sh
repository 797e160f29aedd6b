#!/usr/bin/env bash
# Mutation testing of src/int2planner/metrics/ with mutmut 3 (settings: [tool.mutmut] in
# pyproject.toml; results and the list of surviving mutants: docs/mutation.md).
#
#   scripts/mutation.sh              # a fresh run: deletes mutants/, mutates, tests, scores
#   MUTATION_CHILDREN=4 scripts/mutation.sh
#
# Works from a clean checkout: makes the venv (make install) if there is none and installs mutmut
# into it if missing. Prints killed / total per file and overall, and writes the same table and
# the survivors to mutants/score.txt. Exits 1 if fewer than MUTATION_MIN_SCORE (default 0.90) of
# the mutants are killed.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
PY="$VENV/bin/python"
CHILDREN=${MUTATION_CHILDREN:-2}
MIN_SCORE=${MUTATION_MIN_SCORE:-0.90}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}

[ -x "$PY" ] || make install VENV="$VENV"
"$PY" -c "import mutmut" 2>/dev/null || "$PY" -m pip install -q "mutmut>=3.3,<4"

rm -rf mutants
start=$(date +%s)
"$VENV/bin/mutmut" run --max-children "$CHILDREN"
wall=$(($(date +%s) - start))
"$VENV/bin/mutmut" results --all true >mutants/results.txt

"$PY" - "$wall" "$MIN_SCORE" <<'EOF'
import collections
import re
import sys

wall, min_score = int(sys.argv[1]), float(sys.argv[2])
by_file = collections.defaultdict(collections.Counter)
survivors = []
for line in open("mutants/results.txt", encoding="utf-8"):
    m = re.match(r"\s*(\S+?)\.x[_ǁ].*__mutmut_\d+: (.+)$", line)
    if not m:
        continue
    module, status = m.group(1), m.group(2).strip()
    path = "src/" + module.replace(".", "/") + ".py"
    by_file[path][status] += 1
    if status != "killed":
        survivors.append(f"{line.split(':')[0].strip()}: {status}")
out = [f"{'file':<58} {'killed':>7} {'total':>6} {'score':>7}  other"]
total = collections.Counter()
for path in sorted(by_file):
    c = by_file[path]
    total.update(c)
    n = sum(c.values())
    other = ", ".join(f"{k} {v}" for k, v in sorted(c.items()) if k != "killed")
    out.append(f"{path:<58} {c['killed']:>7} {n:>6} {c['killed'] / n:>7.1%}  {other}")
n = sum(total.values())
score = total["killed"] / n if n else 0.0
other = ", ".join(f"{k} {v}" for k, v in sorted(total.items()) if k != "killed")
out.append(f"{'all of src/int2planner/metrics/':<58} {total['killed']:>7} {n:>6} {score:>7.1%}  {other}")
out.append(f"wall time {wall // 60} min {wall % 60} s")
text = "\n".join(out)
print(text)
with open("mutants/score.txt", "w", encoding="utf-8") as f:
    f.write(text + "\n\nsurvivors (mutmut show NAME):\n" + "\n".join(survivors) + "\n")
print(f"{len(survivors)} mutants not killed: mutants/score.txt")
sys.exit(0 if score >= min_score else 1)
EOF
