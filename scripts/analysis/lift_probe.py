# Analysis only (not part of handful, not run by the tests): how much the
# hand would know a little way into the lift, against the closed frame
# alone. Boosted trees (scikit-learn) on one moment's readings (joints,
# strain, the 96 cells, pad sums, the wrist wrench, the TCP height) and
# their change since the closed frame, 5-fold cross-validated.
# docs/estimators.md quotes its output (session 12).
#
#   pip install scikit-learn mcap numpy
#   python3 scripts/analysis/lift_probe.py data/ball-eval data/cube-eval
#
# The simulator lifts 0.2 m at 0.5 m/s from the closed frame, then holds
# still for 0.3 s (docs/simulator.md): 8 ms is 4 mm up, 400 ms the top,
# 700 ms the settled frame.
import sys, json, glob, bisect
import numpy as np
from mcap.reader import make_reader
from sklearn.ensemble import HistGradientBoostingRegressor
from sklearn.model_selection import KFold

DTS_MS = [0, 8, 24, 80, 400, 700]
def trials(dirname):
    out = []
    for path in sorted(glob.glob(dirname + '/*.mcap')):
        cur = None
        with open(path, 'rb') as f:
            for sch, ch, msg in make_reader(f).iter_messages():
                t = ch.topic.split('/', 2)[2]
                d = json.loads(msg.data)
                if t == 'trial/event':
                    ph = d['phase']
                    if ph == 'start':
                        cur = {'hands': [], 'arms': [], 'closed': None}
                    elif ph == 'closed':
                        cur['closed'] = d['stamp_ns']
                    elif ph == 'end':
                        cur['label'] = d['label']
                        out.append(cur)
                elif t == 'hand/state' and cur is not None:
                    cur['hands'].append(d)
                elif t == 'arm/state' and cur is not None:
                    cur['arms'].append(d)
    return out

def feats(tr, dt_ms):
    t = tr['closed'] + dt_ms * 1_000_000
    hs = [h['stamp_ns'] for h in tr['hands']]
    i = max(0, bisect.bisect_right(hs, t) - 1)
    h = tr['hands'][i]
    as_ = [a['stamp_ns'] for a in tr['arms']]
    j = max(0, bisect.bisect_right(as_, t) - 1)
    a = tr['arms'][j]
    tac = h['tactile']
    cells = np.concatenate([tac[k] for k in ('palm', 'f1', 'f2', 'f3')])
    sums = [sum(tac[k]) for k in ('palm', 'f1', 'f2', 'f3')]
    return np.concatenate([h['joints'], h['strain'], cells, sums, a['wrench'], [a['tcp_pose'][2]]])

def main(d):
    ts = [t for t in trials(d) if t['closed'] is not None and t['label'] is not None]
    y = np.array([t['label'] for t in ts], float)
    print(d, len(ts), 'trials; label mean %.2f var %.2f' % (y.mean(), y.var()))
    base = np.array([feats(t, 0) for t in ts])
    for dt in DTS_MS:
        X = np.array([feats(t, dt) for t in ts])
        if dt:
            X = np.hstack([X, X - base])
        pred = np.zeros_like(y)
        for tr, te in KFold(5, shuffle=True, random_state=0).split(X):
            m = HistGradientBoostingRegressor(max_iter=300, learning_rate=0.05, max_leaf_nodes=15, random_state=0)
            m.fit(X[tr], y[tr]); pred[te] = m.predict(X[te])
        rmse = np.sqrt(np.mean((pred - y) ** 2))
        print('  closed + %3d ms (%5.1f mm up): RMSE %.3f' % (dt, min(dt * 0.5, 200.0), rmse))

for d in sys.argv[1:]:
    main(d)
