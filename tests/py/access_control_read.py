import json, sys, collections
from mcap.reader import make_reader
seqs, counts = [], collections.Counter()
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        topic = channel.topic.split("/", 2)[2]
        counts[topic] += 1
        if topic == "hand/state":
            seqs.append(json.loads(message.data)["seq"])
print(json.dumps({"seqs": seqs, "counts": counts}))
