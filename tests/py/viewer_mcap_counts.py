import json, sys
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
print(json.dumps(counts))
