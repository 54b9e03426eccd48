import json, sys, collections
from mcap.reader import make_reader
counts = collections.Counter()
last, breaks = {}, 0
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
        counts[channel.topic] += 1
        if channel.topic.endswith("/state"):
            seq = json.loads(message.data)["seq"]
            if seq != last.get(channel.topic, -1) + 1:
                breaks += 1
            last[channel.topic] = seq
print(json.dumps({"counts": counts, "breaks": breaks}))
