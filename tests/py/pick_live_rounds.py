# What a recording of a live pick run holds, read with the Python mcap
# library: the pick/round messages, the handful.pick records, and the
# trial phases each round's trial went through.
import json, sys, collections
from mcap.reader import make_reader
rounds, records, phases = [], [], collections.defaultdict(list)
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        if channel.topic.endswith("/pick/round"):
            assert schema.name == "handful.PickRound", schema.name
            rounds.append(json.loads(message.data))
        elif channel.topic.endswith("/trial/event"):
            e = json.loads(message.data)
            phases[str(e["trial_id"])].append(e["phase"])
    for m in reader.iter_metadata():
        if m.name == "handful.pick":
            records.append(dict(m.metadata))
print(json.dumps({"rounds": rounds, "records": records, "phases": phases}))
