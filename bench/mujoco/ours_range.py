#!/usr/bin/env python3
"""The sweep's trials rerun one by one: `handful sim pile` with the
sweep's pile seeds (their tops, beside the peer's), then `handful sim trial
--json` for every pre-grasp, the sweep's defaults otherwise; its labels
are checked against the sweep's, and its closed frames tallied as the hand
states carry them (encoder counts), beside the sweep's own tally of the
true angles. Not timed: the speed comes from the sweep itself (compare.sh).

    ours_range.py --handful /path/to/handful --piles 2 --threads 2
"""

import argparse
import json
import math
import os
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from peer import DEFAULT_SEED, GRID_FINGERS_DEG, GRID_SPREADS_DEG, range_tally, top_z


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--handful", default="handful")
    ap.add_argument("--piles", type=int, default=4)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--threads", type=int, default=2, help="trials run at once")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        piles = []
        for i in range(args.piles):
            path = os.path.join(tmp, f"pile{i}.json")
            subprocess.run([args.handful, "sim", "pile", "--seed", str(args.seed + i), "--out", path],
                           check=True, capture_output=True)
            with open(path) as f:
                snap = json.load(f)
            z = np.array([o["position"][2] for o in snap["objects"]])
            half = snap["pile"]["object"]["size"] / 2
            piles.append({"path": path, "seed": args.seed + i, "settle_seconds": snap["settle_seconds"],
                          "top_z": top_z(z, half, snap["bin"]["origin"][2])})

        def trial(job):
            pile, s, f = job
            r = subprocess.run([args.handful, "sim", "trial", "--pile", pile["path"], "--spread", f"{s:g}",
                                "--fingers", f"{f:g},{f:g},{f:g}", "--json"], capture_output=True, text=True)
            if r.returncode != 0:
                return None
            return json.loads(r.stdout)

        jobs = [(p, s, f) for p in piles for s in GRID_SPREADS_DEG for f in GRID_FINGERS_DEG]
        with ThreadPoolExecutor(args.threads) as pool:
            results = list(pool.map(trial, jobs))

    ok = [r for r in results if r is not None]
    hist = [0] * 5
    for r in ok:
        hist[min(r["label"], 4)] += 1
    # The closed frame's joints as the hand state carries them: encoder
    # counts (0.0007 deg), the nearest our CLI prints to the true angles.
    closed = [[math.radians(v) for v in r["before_lift"]["joints_deg"]] for r in ok]
    refused = [{"spread_deg": s, "finger_deg": f} for (p, s, f), r in zip(jobs, results)
               if r is None and p is piles[0]]
    print(json.dumps({
        "trials": len(ok),
        "refused": len(jobs) - len(ok),
        "refused_pre_grasps": refused,
        "histogram": hist,
        "closed_range": range_tally(closed),
        "piles": [{k: v for k, v in p.items() if k != "path"} for p in piles],
    }, indent=2))


if __name__ == "__main__":
    main()
