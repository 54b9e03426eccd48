# Analysis only (not part of handful, not run by the tests): where the
# objects held after the lift lie against the grasp hull, the convex hull of
# the fingers' M, D and P points that the volume bound fills
# (docs/estimators.md). Reads a collection's trial logs (each trial's last
# SceneState, ArmState and HandState, after the hold) and asks
# `handful model hand` for the grasp points of the after-lift joints.
# Needs the Python packages mcap, numpy and scipy.
#
#   python3 scripts/analysis/hull.py --handful target/release/handful data/ball-eval
import argparse, glob, json, subprocess
from collections import defaultdict

import numpy as np
from mcap.reader import make_reader
from scipy.spatial import ConvexHull, Delaunay

ap = argparse.ArgumentParser()
ap.add_argument('--handful', default='handful')
ap.add_argument('data', help='a directory of trial logs')
a = ap.parse_args()

# Densest packing of equal spheres (the volume bound's for balls; cubes tile).
PACKING = {'ball': np.pi / np.sqrt(18), 'cube': 1.0, 'foam_cube': 1.0}
RANGE = [np.pi] + [np.radians(140), np.radians(48)] * 3


def rotation(v):
    """The rotation matrix of a UR axis-angle vector."""
    v = np.asarray(v, float)
    th = np.linalg.norm(v)
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def trials(directory):
    for path in sorted(glob.glob(directory + '/*.mcap')):
        with open(path, 'rb') as f:
            scene, arm, hand, label, cur = {}, {}, {}, {}, None
            for schema, _, msg in make_reader(f).iter_messages():
                if schema is None:
                    continue
                if schema.name == 'handful.TrialEvent':
                    e = json.loads(msg.data)
                    cur = e['trial_id']
                    if e.get('label') is not None:
                        label[cur] = e['label']
                elif schema.name == 'handful.SceneState':
                    s = json.loads(msg.data)
                    scene[s['trial_id']] = s
                elif schema.name == 'handful.ArmState' and cur is not None:
                    arm[cur] = msg.data
                elif schema.name == 'handful.HandState' and cur is not None:
                    hand[cur] = msg.data
            for t, s in scene.items():
                if t in arm and t in hand and t in label:
                    yield label[t], s, json.loads(arm[t]), json.loads(hand[t])


by = defaultdict(lambda: [0, 0, 0])
for lab, scene, arm, hand in trials(a.data):
    # Readings a few hundredths of a degree past a stop are put on it: the
    # hand model refuses readings outside the ranges.
    joints = [min(max(v, 0.0), hi) for v, hi in zip(hand['joints'], RANGE)]
    out = subprocess.run([a.handful, 'model', 'hand', '--json', '--joints', ','.join(map(str, joints))],
                         capture_output=True, text=True, check=True).stdout
    pts = np.array([p for fg in json.loads(out)['fingers'] for p in (fg['m'], fg['d'], fg['p'])])
    R, t = rotation(arm['tcp_pose'][3:]), np.array(arm['tcp_pose'][:3])
    held = [R.T @ (np.array(o['position']) - t) for o in scene['objects'] if o['held']]
    if not scene['objects']:
        continue
    o = scene['objects'][0]
    one = np.pi / 6 * o['size'] ** 3 if o['kind'] == 'ball' else o['size'] ** 3
    bound = ConvexHull(pts).volume * PACKING[o['kind']] / one
    inside = sum(Delaunay(pts).find_simplex(p) >= 0 for p in held)
    key = 'held more than the bound' if lab > np.floor(bound) else 'within the bound'
    by[key][0] += 1
    by[key][1] += len(held)
    by[key][2] += int(inside)
for k, (n, held, inside) in sorted(by.items()):
    print(f'{k}: {n} trials, {held} objects held, {inside} of them '
          f'({100 * inside / max(held, 1):.0f} %) with their centre inside the grasp hull')
