#!/usr/bin/env python3
"""The re-grasp gate's threshold, chosen on piles of its own.

Reads the debug logs of `handful pick --protocol opo --goal N --policy table
--policy regrasp -v --log-format json` (one per goal, given as N=LOG) and,
trial by trial on the same piles, what a gate at probability P would have
done: a trial `regrasp` did not re-grasp is the same grasp and lift as
`table`'s; one it re-grasped keeps `regrasp`'s outcome when its first
decision gave the goal less than P, and takes `table`'s (lifted at once)
otherwise. This counts the gate at the first decision only; a run with
`--regrasp-gate below:P` applies it at every decision and is what the
measured figures come from.

    python3 scripts/analysis/regrasp_gate.py 1=tune-1.log 2=tune-2.log ...
"""
import json
import math
import sys


def wilson(k, n, z=1.96):
    if n == 0:
        return (0.0, 0.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def trials(path):
    out = {}
    for line in open(path):
        try:
            e = json.loads(line)
        except ValueError:
            continue
        f = e.get("fields", {})
        if f.get("message") != "trial done":
            continue
        out[(f["policy"], f["trial"])] = f
    return out


def main(args):
    goals = {}
    for a in args:
        n, path = a.split("=", 1)
        goals[int(n)] = trials(path)
    grid = [round(0.05 * i, 2) for i in range(21)]
    total = {p: 0 for p in grid}
    count = 0
    for n, t in sorted(goals.items()):
        ids = sorted(k for (pol, k) in t if pol == "table" and ("regrasp", k) in t)
        mismatched = 0
        for k in ids:
            a, b = t[("table", k)], t[("regrasp", k)]
            if b["regrasps"] == 0 and a["count"] != b["count"]:
                mismatched += 1
        print(f"n = {n}: {len(ids)} trials; table {sum(t[('table', k)]['success'] for k in ids)}, "
              f"regrasp {sum(t[('regrasp', k)]['success'] for k in ids)}; "
              f"not re-grasped yet another outcome than table's: {mismatched}")
        row = []
        for p in grid:
            ok = 0
            for k in ids:
                a, b = t[("table", k)], t[("regrasp", k)]
                gated = b["regrasps"] > 0 and (b.get("first_p_goal") or 0.0) >= p
                ok += (a if gated else b)["success"]
            total[p] += ok
            row.append(f"{p:.2f}:{100 * ok / len(ids):.1f}")
        count += len(ids)
        print("   ", " ".join(row))
    best = max(grid, key=lambda p: (total[p], -p))
    lo, hi = wilson(total[best], count)
    print(f"over every goal ({count} trials): best P = {best}: {100 * total[best] / count:.1f} % "
          f"[{100 * lo:.1f}, {100 * hi:.1f}]; P = 1 (re-grasp on the class: regrasp) "
          f"{100 * total[1.0] / count:.1f} %, P = 0 (never: table) {100 * total[0.0] / count:.1f} %")


if __name__ == "__main__":
    main(sys.argv[1:])
