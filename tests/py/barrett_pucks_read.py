import json, sys
from mcap.reader import make_reader
hands, events = [], []
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        m = json.loads(message.data)
        if channel.topic.endswith("/hand/state"):
            t = m["tactile"]
            hands.append([m["seq"], m["stamp_ns"], m["joints"], m["strain"], t["palm"] + t["f1"] + t["f2"] + t["f3"]])
        elif channel.topic.endswith("/trial/event"):
            events.append(m)
print(json.dumps({"hands": hands, "events": events}))
