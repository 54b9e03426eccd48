import json, sys
from mcap.reader import make_reader
labels, decisions, counts = {}, {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        m = json.loads(message.data)
        if channel.topic.endswith("/trial/event") and m["label"] is not None:
            labels[str(m["trial_id"])] = m["label"]
        if channel.topic.endswith("/estimate/count") and m["decision"] and m["valid"]:
            decisions.setdefault(str(m["trial_id"]), {})[m["method"]] = m["count"]
print(json.dumps({"labels": labels, "decisions": decisions, "counts": counts}))
