import json, sys
from mcap.reader import make_reader
out = []
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(topics=["handful/" + sys.argv[2] + "/arm/state"]):
        m = json.loads(message.data)
        out.append([m["q"], m["qd"], m["tcp_pose"], m["wrench"], m["seq"]])
print(json.dumps(out))
