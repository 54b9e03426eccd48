# A trial log of `handful trials run` against the commanded cell, read with
# the Python mcap reader: each trial's metadata (label, its source, the
# pile count), its events in the protocol's order, the wrist's vertical
# force in the arm states recorded while the runner weighed (the 0.5 s
# before `start`, the 0.5 s after `settled`), and the simulated ground
# truth of the scene then (how many objects the hand held); the live
# estimator's decisions (method `closing`) per trial, with its events'
# stamps, for a run with a goal; when the hand closed in free air (every
# inner link past CLOSED).
import json, statistics, sys
from mcap.reader import make_reader

path, robot = sys.argv[1], sys.argv[2]
trials, events, scenes, arm, decisions, hand = {}, {}, [], [], {}, []
# rad: past any pre-shape a trial uses, short of the inner stop (140 deg)
# that a hand closing on nothing reaches.
CLOSED = 2.0
with open(path, "rb") as f:
    reader = make_reader(f)
    for m in reader.iter_metadata():
        if m.name == "handful.trial":
            trials[m.metadata["trial_id"]] = dict(m.metadata)
    for schema, channel, message in reader.iter_messages():
        if channel.topic == "handful/%s/trial/event" % robot:
            e = json.loads(message.data)
            events.setdefault(str(e["trial_id"]), []).append(e)
        elif channel.topic == "handful/%s/hand/state" % robot:
            h = json.loads(message.data)
            hand.append((h["stamp_ns"], min(h["joints"][k] for k in (1, 3, 5))))
        elif channel.topic == "handful/%s/arm/state" % robot:
            a = json.loads(message.data)
            arm.append((a["stamp_ns"], a["wrench"][2]))
        elif channel.topic == "handful/%s/estimate/count" % robot:
            e = json.loads(message.data)
            if e["decision"] and e["method"] == "closing":
                decisions.setdefault(str(e["trial_id"]), []).append(
                    {"count": e["count"] if e["valid"] else None, "expected": e["expected"],
                     "stamp_ns": e["stamp_ns"]})
        elif channel.topic == "handful/%s/sim/scene" % robot:
            s = json.loads(message.data)
            scenes.append((s["stamp_ns"], sum(1 for o in s["objects"] if o["held"])))
out = {"trials": trials, "phases": {}, "held_at_settled": {}, "held_before": {}, "sources": {}, "force": {},
       "decisions": decisions, "event_stamps": {}, "closings": []}
hand.sort()
# The stamp of every hand state where every inner link passed CLOSED.
out["closings"] = [st for (st, a), (_, b) in zip(hand[1:], hand) if a > CLOSED >= b]
WINDOW = 500_000_000


def force(a, b):
    f = [z for (st, z) in arm if a <= st <= b]
    return {"mean": statistics.fmean(f), "sd": statistics.pstdev(f), "n": len(f)} if f else None


for t, es in events.items():
    out["phases"][t] = [e["phase"] for e in es]
    out["event_stamps"][t] = [e["stamp_ns"] for e in es]
    out["sources"][t] = [e["source"] for e in es if e["phase"] == "end"]
    start = [e["stamp_ns"] for e in es if e["phase"] == "start"]
    if start:
        # Every count while the wrist is weighed before the grasp (the
        # 0.5 s before start): what the hand still held from before.
        out["held_before"][t] = sorted({h for (st, h) in scenes if start[0] - WINDOW <= st <= start[0]})
    settled = [e["stamp_ns"] for e in es if e["phase"] == "settled"]
    end = [e["stamp_ns"] for e in es if e["phase"] == "end"]
    if settled and end:
        # Every count the scenes show while the wrist is weighed (between
        # settled and end).
        out["held_at_settled"][t] = sorted({h for (st, h) in scenes if settled[0] <= st <= end[0]})
        out["force"][t] = {
            "before": force(start[0] - WINDOW, start[0]),
            "after": force(settled[0], settled[0] + WINDOW),
        }
print(json.dumps(out))
