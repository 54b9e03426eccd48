import json, sys, collections
from mcap.reader import make_reader
counts = collections.Counter()
last = {}
bad = 0
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
        topic = channel.topic.split("/", 2)[2]
        counts[topic] += 1
        if topic in ("hand/state", "arm/state"):
            seq = json.loads(message.data)["seq"]
            # One bridge run: seq counts on across trials.
            if seq != last.get(topic, -1) + 1:
                bad += 1
            last[topic] = seq
print(json.dumps({"counts": counts, "seq_breaks": bad}))
