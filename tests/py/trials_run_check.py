# A trial log of `handful trials run` against the commanded cell, read with
# the Python mcap reader: each trial's metadata (label, its source, the
# pile count), its events in the protocol's order, and the simulated
# ground truth of the scene at the end of the hold (how many objects the
# hand held) beside the label.
import json, sys
from mcap.reader import make_reader

path, robot = sys.argv[1], sys.argv[2]
trials, events, scenes = {}, {}, []
with open(path, "rb") as f:
    reader = make_reader(f)
    for m in reader.iter_metadata():
        if m.name == "handful.trial":
            trials[m.metadata["trial_id"]] = dict(m.metadata)
    for schema, channel, message in reader.iter_messages():
        if channel.topic == "handful/%s/trial/event" % robot:
            e = json.loads(message.data)
            events.setdefault(str(e["trial_id"]), []).append(e)
        elif channel.topic == "handful/%s/sim/scene" % robot:
            s = json.loads(message.data)
            scenes.append((s["stamp_ns"], sum(1 for o in s["objects"] if o["held"])))
out = {"trials": trials, "phases": {}, "held_at_settled": {}, "sources": {}}
for t, es in events.items():
    out["phases"][t] = [e["phase"] for e in es]
    out["sources"][t] = [e["source"] for e in es if e["phase"] == "end"]
    settled = [e["stamp_ns"] for e in es if e["phase"] == "settled"]
    end = [e["stamp_ns"] for e in es if e["phase"] == "end"]
    if settled and end:
        # Every count the scenes show while the wrist is weighed (between
        # settled and end).
        out["held_at_settled"][t] = sorted({h for (st, h) in scenes if settled[0] <= st <= end[0]})
print(json.dumps(out))
