import json, sys, glob, jsonschema
from mcap.reader import make_reader
trials = {}
messages = 0
for path in sorted(glob.glob(sys.argv[1] + "/*.mcap")):
    with open(path, "rb") as f:
        reader = make_reader(f)
        validators = {}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in validators:
                validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[schema.id].validate(json.loads(message.data))
            messages += 1
        for m in reader.iter_metadata():
            if m.name == "handful.trial":
                trials[m.metadata["trial_id"]] = int(m.metadata["label"])
print(json.dumps({"trials": trials, "messages": messages}))
