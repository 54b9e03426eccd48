"""The decision estimates (those made at a trial's `closed` event) in
trial logs, read with the `mcap` package: one JSON object keyed
"<trial>/<method>/<channel kind>", the latency (a measurement) left out."""
import json
import sys

from mcap.reader import make_reader

out = {}
for path in sys.argv[1:]:
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if "/estimate/count" not in channel.topic:
                continue
            e = json.loads(message.data)
            if not e["decision"]:
                continue
            e.pop("latency_ns")
            kind = "live" if channel.topic.endswith("/estimate/count") else "new"
            out["%d/%s/%s" % (e["trial_id"], e["method"], kind)] = e
print(json.dumps(out, sort_keys=True))
