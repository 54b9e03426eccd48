#!/usr/bin/env bash
# One run, one machine: our `handful sim sweep` and the MuJoCo peer on the
# same number of piles, the same grid and the same threads, timed back to
# back; then our joint-range figure on the sweep's trials (untimed). Prints
# both and the ratios (ours / MuJoCo).
#
#   bench/mujoco/compare.sh --handful target/release/handful --piles 2 --threads 2
#
# Options: --handful BIN (default: handful on PATH), --piles K (2),
# --threads T (2), --seed S (100, the sweep's), --solvers "Newton CG"
# (MuJoCo solvers to run, one peer run each), --out DIR (keep the JSON
# there; default a temporary directory). PEER_PYTHON overrides the venv's
# python.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
handful=handful
piles=2
threads=2
seed=100
solvers="Newton CG"
out=""
py=${PEER_PYTHON:-$HOME/.cache/handful/mujoco-venv/bin/python}

while [ $# -gt 0 ]; do
    case $1 in
        --handful) handful=$2; shift 2 ;;
        --piles) piles=$2; shift 2 ;;
        --threads) threads=$2; shift 2 ;;
        --seed) seed=$2; shift 2 ;;
        --solvers) solvers=$2; shift 2 ;;
        --out) out=$2; shift 2 ;;
        *) echo "compare.sh: unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
    esac
done
if [ ! -x "$py" ]; then
    echo "compare.sh: no python at $py; make the venv (bench/mujoco/README.md)" >&2
    exit 2
fi
if [ -z "$out" ]; then
    out=$(mktemp -d)
fi
mkdir -p "$out"

{
    echo "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
    echo "host: $(uname -srm), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
    echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
    echo "handful: $("$handful" --version)"
    echo "command: $0 --handful $handful --piles $piles --threads $threads --seed $seed --solvers \"$solvers\""
} | tee "$out/run.txt"

echo "ours: handful sim sweep ..." >&2
"$handful" sim sweep --piles "$piles" --threads "$threads" --seed "$seed" --json > "$out/ours.json"
for s in $solvers; do
    echo "mujoco ($s): peer.py ..." >&2
    "$py" "$here/peer.py" --handful "$handful" --piles "$piles" --threads "$threads" --seed "$seed" \
        --solver "$s" --json > "$out/mujoco-$s.json"
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)" | tee -a "$out/run.txt"
echo "ours: the sweep's trials again one by one (handful sim trial per pre-grasp, untimed; piles' tops, labels checked) ..." >&2
"$py" "$here/ours_range.py" --handful "$handful" --piles "$piles" --threads "$threads" --seed "$seed" \
    > "$out/ours_range.json"

"$py" - "$out" $solvers <<'EOF'
import json, sys

out, solvers = sys.argv[1], sys.argv[2:]
load = lambda name: json.load(open(f"{out}/{name}.json"))
ours, rng = load("ours"), load("ours_range")
# The sweep's own tally of the closed frames' true joint angles.
c = ours["closed_range"]
c["within_1deg"] = 1 - c["beyond_1deg"] / max(c["frames"], 1)
rows = [("handful (rapier)", ours)] + [(f"mujoco {s}", load(f"mujoco-{s}")) for s in solvers]

def pct(h, n):
    return " ".join(f"{100 * v / max(n, 1):.0f}" for v in h)

print()
print("| simulator | trials (refused) | trials/s | real-time factor | s simulated per trial "
      "| held 0/1/2/3/4+ (%) | held >= 1 | closed frames within 1 deg | > 3 deg | worst deg |")
print("|---|---|---|---|---|---|---|---|---|---|")
for name, r in rows:
    c = r["closed_range"]
    print(f"| {name} | {r['trials']} ({r['refused']}) | {r['trials_per_second']:.2f} "
          f"| {r['real_time_factor']:.2f}x | {r['sim_seconds_per_trial']:.2f} "
          f"| {pct(r['histogram'], r['trials'])} | {100 * r['held_share']:.1f} % "
          f"| {100 * c['within_1deg']:.2f} % of {c['frames']} | {c['beyond_3deg']} | {c['worst_deg']:.3f} |")
print()
for name, r in rows[1:]:
    print(f"ours / {name}: trials/s {ours['trials_per_second'] / r['trials_per_second']:.1f}x, "
          f"real-time factor {ours['real_time_factor'] / r['real_time_factor']:.1f}x")
if rng["histogram"] != ours["histogram"]:
    print("note: the per-trial rerun's labels differ from the sweep's:", rng["histogram"], ours["histogram"])
r = rng["closed_range"]
print(f"ours, the closed frames as the hand states carry them (encoder counts, the rerun): "
      f"{100 * r['within_1deg']:.2f} % of {r['frames']} within 1 deg, {r['beyond_3deg']} beyond 3 deg, "
      f"worst {r['worst_deg']:.3f} deg")
print()
print("piles, pile top (m): ours", ", ".join(f"{p['seed']}: {p['top_z']:.3f}" for p in rng["piles"]))
for name, r in rows[1:]:
    print(f"  {name}:", "; ".join(
        f"{p['seed']}: top {p['top_z']:.3f}, {'settled' if p['settled'] else 'not settled'} "
        f"after {p['settle_seconds']:.2f} s, {p['outside_bin']} outside the bin"
        for p in r["piles_settled"]))
    hp = r["hand_ball_penetration_closed_mm"]
    print(f"  {name}: hand-ball penetration at the closed frame median {hp['median']:.2f} mm, "
          f"worst {hp['worst']:.2f} mm; time inside mj_step {100 * r['physics_share']:.0f} %")
print(f"  ours: time inside rapier's step {100 * ours['physics_share']:.0f} %")
EOF
echo "JSON in $out" >&2
