import json, sys, collections
from mcap.reader import make_reader
counts = collections.Counter()
last = {}
gaps = 0
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        counts[channel.topic] += 1
        if channel.topic.endswith("hand/state") or channel.topic.endswith("arm/state"):
            seq = json.loads(message.data)["seq"]
            # One bridge run: seq counts on across trials.
            if seq != last.get(channel.topic, -1) + 1:
                gaps += 1
            last[channel.topic] = seq
    summary = reader.get_summary()
print(json.dumps({"counts": counts, "gaps": gaps, "indexed": summary is not None}))
