#!/usr/bin/env python3
"""How well a first pass's share of exactly n predicts a second pass's.

For each pre-grasp the second pass measured again (on piles of its own),
compares the first pass's share of trials holding exactly n, taken from
the pre-grasp's own trials and from its trials pooled with its neighbours
on the paper grid (one step or less in every angle: 20 deg of spread,
6 deg a finger; F1 and F2 swapped when F1 would be the larger), against
the second pass's share. Prints the root-mean-square difference per n.

    python3 scripts/analysis/table_pooling.py models/ball/first-pass.json datasets/ball-pass2/pre-grasps.json

Standard library only.
"""

import itertools
import json
import math
import sys

STEPS = (20.0, 6.0, 6.0, 6.0)


def key(shape):
    return tuple(round(a * 100) for a in shape)


def neighbours(shape):
    out = set()
    for d in itertools.product((-1, 0, 1), repeat=4):
        if d == (0, 0, 0, 0):
            continue
        n = [a + k * s for a, k, s in zip(shape, d, STEPS)]
        if n[1] > n[2]:
            n[1], n[2] = n[2], n[1]
        if key(n) != key(shape):
            out.add(key(n))
    return out


def share(held, n):
    total = sum(held)
    return (held[n] if n < len(held) else 0) / total if total else 0.0


def main(first_path, second_path):
    first = json.load(open(first_path))["pre_grasps"]
    second = json.load(open(second_path))["pre_grasps"]
    by_key = {key(p["shape"]): p["held"] for p in first}

    def pooled(shape):
        held = list(by_key[key(shape)])
        for k in neighbours(shape):
            other = by_key.get(k)
            if other is None:
                continue
            held += [0] * (len(other) - len(held))
            for i, c in enumerate(other):
                held[i] += c
        return held

    measured = [p for p in second if key(p["shape"]) in by_key]
    print(f"{len(measured)} pre-grasps of {second_path} found in {first_path}")
    print("n  own trials  pooled with neighbours")
    for n in range(1, 5):
        own = pool = 0.0
        for p in measured:
            truth = share(p["held"], n)
            own += (share(by_key[key(p["shape"])], n) - truth) ** 2
            pool += (share(pooled(p["shape"]), n) - truth) ** 2
        m = len(measured)
        print(f"{n}  {math.sqrt(own / m):.3f}       {math.sqrt(pool / m):.3f}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
