import json, sys
from mcap.reader import make_reader
gaps, seqs = [], []
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    for schema, channel, message in r.iter_messages(topics=["handful/" + sys.argv[2] + "/hand/state"]):
        seqs.append(json.loads(message.data)["seq"])
    for m in r.iter_metadata():
        if m.name == "handful.gap":
            gaps.append(m.metadata)
print(json.dumps({"gaps": gaps, "seqs": seqs}))
