# Our own channels of a trial log, message by message (topic, time, bytes),
# the topics of the Foxglove channels, and their messages the same way.
import hashlib, json, sys
from mcap.reader import make_reader
ours, foxglove, scene = [], set(), []
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        row = [channel.topic, message.log_time, hashlib.sha256(message.data).hexdigest()]
        if schema.name.startswith("foxglove."):
            foxglove.add(channel.topic)
            scene.append(row)
        else:
            ours.append(row)
print(json.dumps({"ours": ours, "foxglove": sorted(foxglove), "scene": scene}))
