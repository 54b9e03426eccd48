import json, sys
from mcap.reader import make_reader
out = {"live": {}, "new": {}, "channels": []}
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        if "/estimate/count" not in channel.topic:
            continue
        kind = "live" if channel.topic.endswith("/estimate/count") else "new"
        if channel.topic not in out["channels"]:
            out["channels"].append(channel.topic)
        e = json.loads(message.data)
        e.pop("latency_ns")
        key = "%d/%d/%d/%s/%s" % (e["trial_id"], e["stamp_ns"], e["hand_seq"], e["method"], e["decision"])
        assert key not in out[kind], key
        out[kind][key] = e
print(json.dumps(out))
