import json, sys, collections, jsonschema
from mcap.reader import make_reader
counts = collections.Counter()
validators = {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages():
        assert schema.encoding == "jsonschema", schema.encoding
        assert channel.message_encoding == "json"
        if schema.id not in validators:
            validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
        validators[schema.id].validate(json.loads(message.data))
        counts[channel.topic] += 1
    trials = [dict(m.metadata) for m in reader.iter_metadata() if m.name == "handful.trial"]
    session = [dict(m.metadata) for m in reader.iter_metadata() if m.name == "handful.session"]
print(json.dumps({"counts": counts, "trials": trials, "session": session}))
