# Analysis only (not part of handful, not run by the tests): where the
# objects press on the hand at the closed frame, against what stays held
# after the lift. Runs `handful sim trial --json` (its contacts_before_lift
# and held_after_lift) on the pre-grasps a collection selected, on fresh
# piles, and sums by kind of link and face. docs/estimators.md quotes its
# output.
#
#   python3 scripts/analysis/census.py --handful target/release/handful \
#       --manifest data/cube-pass2/manifest.json --objects cube --count 250 \
#       --seeds 77,78
#
# Faces (docs/simulator.md, the contact census): front is the side a finger
# closes with (the outer links' pads) and the palm's surface; back the
# other side; side across a link's width; tip and base its ends.
import argparse, json, subprocess, sys
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor

ap = argparse.ArgumentParser()
ap.add_argument('--handful', default='handful')
ap.add_argument('--manifest', required=True, help="a collection's manifest.json with `selected` pre-grasps")
ap.add_argument('--objects', required=True)
ap.add_argument('--count', type=int, required=True)
ap.add_argument('--seeds', default='77', help='comma-separated pile seeds, each run on every pre-grasp')
ap.add_argument('--jobs', type=int, default=2)
ap.add_argument('--sim-config', help='a simulator configuration, as `handful sim config` prints it')
ap.add_argument('--oracle', action='store_true',
                help='also fit boosted trees (scikit-learn, 5-fold) on each trial\'s census and joints, '
                     'and on the sensor summary `sim trial` prints, against the label')
a = ap.parse_args()

shapes = [s['shape'] for s in json.load(open(a.manifest))['selected']]
seeds = [int(s) for s in a.seeds.split(',')]
jobs = [(sh, sd) for sd in seeds for sh in shapes]

def run(job):
    (spread, f1, f2, f3), seed = job
    out = subprocess.run([a.handful, 'sim', 'trial', '--objects', a.objects, '--count', str(a.count),
                          '--seed', str(seed), '--spread', str(spread), '--fingers', f'{f1},{f2},{f3}', '--json']
                         + (['--sim-config', a.sim_config] if a.sim_config else []),
                         capture_output=True, text=True)
    if out.returncode != 0:
        # A pre-grasp the simulator refuses (it does not fit) is skipped, said so.
        return None, out.stderr.strip().splitlines()[-1] if out.stderr.strip() else 'failed'
    return json.loads(out.stdout), None

def kind(link):
    return 'palm' if link == 'palm' else link.split('_')[1]

rows = defaultdict(lambda: [set(), set(), 0.0, 0.0])  # objects, held objects, force, force of held
held_total = held_untouched = trials = 0
hist = defaultdict(int)
refused = []
order = [(l, f) for l in ('palm', 'inner', 'outer') for f in ('front', 'back', 'side', 'tip', 'base')]
census_x, sensor_x, labels = [], [], []
with ThreadPoolExecutor(a.jobs) as ex:
    for t, (r, err) in enumerate(ex.map(run, jobs)):
        if r is None:
            refused.append(err)
            continue
        trials += 1
        hist[min(r['label'], 4)] += 1
        held = set(r['held_after_lift'])
        touched = defaultdict(set)
        for c in r['contacts_before_lift']:
            key = (kind(c['link']), c['face'])
            obj = (t, c['object'])
            row = rows[key]
            row[0].add(obj)
            row[2] += c['force']
            if c['object'] in held:
                row[1].add(obj)
                row[3] += c['force']
            touched[c['object']].add(key)
        per = {key: [set(), 0.0, 0.0] for key in order}
        for c in r['contacts_before_lift']:
            p = per[(kind(c['link']), c['face'])]
            p[0].add(c['object'])
            p[1] += c['force']
            p[2] = max(p[2], c['force'])
        b = r['before_lift']
        census_x.append([v for key in order for v in (len(per[key][0]), per[key][1], per[key][2])]
                        + [r['in_contact_before_lift']] + b['joints_deg'])
        sensor_x.append(b['tactile_sum'] + [b['cells_pressed']] + b['joints_deg'] + b['strain'] + b['wrench_force'])
        labels.append(r['label'])
        for o in held:
            held_total += 1
            if not touched[o]:
                held_untouched += 1

print(f'{trials} trials ({len(refused)} refused), labels 0/1/2/3/4+: {[hist[k] for k in range(5)]}')
print(f'held after lift: {held_total} objects, {held_untouched} touching nothing at the closed frame')
print(f"{'links':<6} {'face':<6} {'pressing':>9} {'held':>5} {'force N':>9} {'held N':>8}")
for key in order:
    if key in rows:
        o, h, f, fh = rows[key]
        print(f'{key[0]:<6} {key[1]:<6} {len(o):>9} {len(h):>5} {f:>9.1f} {fh:>8.1f}')
held_force = sum(r[3] for r in rows.values())
by_face = defaultdict(float)
for (links, face), r in rows.items():
    by_face[face] += r[3]
shares = ', '.join(f'{f} {100 * by_face[f] / held_force:.0f} %' for f in ('front', 'back', 'side', 'tip', 'base') if held_force > 0)
print(f'held objects press the hand with {held_force:.1f} N: {shares}')
if a.oracle:
    import numpy as np
    from sklearn.ensemble import HistGradientBoostingRegressor
    from sklearn.model_selection import KFold
    y = np.array(labels, dtype=float)
    def cv_rmse(x):
        x, pred = np.array(x, dtype=float), np.zeros(len(y))
        for tr, te in KFold(5, shuffle=True, random_state=0).split(x):
            m = HistGradientBoostingRegressor(max_iter=200, learning_rate=0.05, random_state=0)
            pred[te] = m.fit(x[tr], y[tr]).predict(x[te])
        return float(np.sqrt(np.mean((pred - y) ** 2)))
    print(f'trees, 5-fold RMSE: census and joints {cv_rmse(census_x):.3f}, '
          f'sensor summary {cv_rmse(sensor_x):.3f}, label SD {y.std():.3f}')
if refused:
    print('refused:', refused[0], file=sys.stderr)
