# Analysis only (not part of handful, not run by the tests): how the share
# of grasps that hold something after the lift, and the mean count held,
# move with each physical quantity the simulator's hold rate could depend on
# (docs/simulator.md, known gaps). Every variant changes one field of
# `handful sim config` and runs `handful sim sweep` (the default grid of
# pre-grasps) on the same piles; the 95 % intervals resample piles.
# Nothing here changes a default: it shows which quantity the rate follows.
# Needs only the Python standard library.
#
#   python3 scripts/analysis/hold_rate.py --handful target/release/handful --piles 8
import argparse, json, os, random, subprocess, sys, tempfile

ap = argparse.ArgumentParser()
ap.add_argument('--handful', default='handful')
ap.add_argument('--piles', type=int, default=8, help='piles per variant (one sweep each)')
ap.add_argument('--seed', type=int, default=500, help='pile p is the sweep of seed + p')
ap.add_argument('--objects', default='ball')
ap.add_argument('--count', type=int, help='objects in a pile (the sweep\'s default if not given)')
ap.add_argument('--json', action='store_true', help='print the table as JSON')
a = ap.parse_args()

# (name, what it stands for, path into the configuration, value)
VARIANTS = [
    ('as shipped', 'the defaults', None, None),
    ('shallower 3 cm', 'the hand stops 30 mm above the bin floor (shipped: 4 mm)',
     ('protocol', 'floor_clearance'), 0.03),
    ('shallower 6 cm', 'the hand stops 60 mm above the bin floor',
     ('protocol', 'floor_clearance'), 0.06),
    ('link friction 0.5', 'friction of the hand\'s links 0.5 (shipped 0.8)',
     ('drive', 'friction'), 0.5),
    ('link friction 0.3', 'friction of the hand\'s links 0.3',
     ('drive', 'friction'), 0.3),
    ('object friction 0.2', 'friction of the objects 0.2 (shipped: balls 0.4, cubes 0.7)',
     ('pile', 'object', 'friction'), 0.2),
    ('stall 0.12 N m', 'stall torque at the outer link 0.12 N m (shipped 0.25)',
     ('drive', 'stall_torque'), 0.12),
    ('stall 0.5 N m', 'stall torque 0.5 N m', ('drive', 'stall_torque'), 0.5),
    ('back-drivable', 'the pile may turn a finger back against its motor\'s stall torque '
     '(hold torque = stall torque; shipped: a worm drive holding 20 N m)',
     ('drive', 'hold_torque'), 'stall'),
]


def default_config():
    out = subprocess.run([a.handful, 'sim', 'config'], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def set_field(cfg, path, value):
    node = cfg
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = cfg['drive']['stall_torque'] if value == 'stall' else value


def sweep(config_path, seed):
    cmd = [a.handful, 'sim', 'sweep', '--objects', a.objects, '--piles', '1', '--seed', str(seed),
           '--sim-config', config_path, '--json']
    if a.count:
        cmd += ['--count', str(a.count)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def interval(per_pile, stat, n=2000):
    rng = random.Random(1)
    values = sorted(stat([rng.choice(per_pile) for _ in per_pile]) for _ in range(n))
    return values[int(0.025 * n)], values[int(0.975 * n) - 1]


def held_share(piles):
    trials = sum(sum(h) for h in piles)
    return sum(sum(h[1:]) for h in piles) / trials


def mean_count(piles):
    # The histogram's last bin is ">= 4": counted as 4 (a lower bound).
    trials = sum(sum(h) for h in piles)
    return sum(k * c for h in piles for k, c in enumerate(h)) / trials


rows = []
with tempfile.TemporaryDirectory() as tmp:
    for name, what, path, value in VARIANTS:
        if path and path[0] == 'pile' and a.objects != 'ball':
            # `handful sim config` prints the ball pile; another kind's
            # sweep takes its own object, so this field would not reach it.
            continue
        cfg = default_config()
        if path:
            set_field(cfg, path, value)
        cfg_path = os.path.join(tmp, 'config.json')
        with open(cfg_path, 'w') as f:
            json.dump(cfg, f)
        piles = []
        for p in range(a.piles):
            report = sweep(cfg_path, a.seed + p)
            piles.append(report['histogram'])
            print(f'{name}: pile {p + 1}/{a.piles}', file=sys.stderr)
        hist = [sum(h[k] for h in piles) for k in range(5)]
        rows.append({
            'variant': name, 'what': what, 'trials': sum(hist), 'piles': a.piles,
            'histogram': hist,
            'held_share': held_share(piles), 'held_share_ci95': interval(piles, held_share),
            'mean_count': mean_count(piles), 'mean_count_ci95': interval(piles, mean_count),
        })

if a.json:
    print(json.dumps({'objects': a.objects, 'seeds': [a.seed, a.seed + a.piles - 1],
                      'rows': rows}, indent=1))
else:
    print(f'{a.objects}, piles of seeds {a.seed}-{a.seed + a.piles - 1}, the default grid; '
          '95 % intervals over piles')
    print('| variant | trials | 0 | 1 | 2 | 3 | >= 4 | held >= 1 | mean held (>= 4 as 4) |')
    print('|---|---|---|---|---|---|---|---|---|')
    for r in rows:
        lo, hi = r['held_share_ci95']
        mlo, mhi = r['mean_count_ci95']
        h = ' | '.join(str(x) for x in r['histogram'])
        print(f"| {r['variant']} | {r['trials']} | {h} | {100 * r['held_share']:.0f} % "
              f"[{100 * lo:.0f}, {100 * hi:.0f}] | {r['mean_count']:.2f} [{mlo:.2f}, {mhi:.2f}] |")
