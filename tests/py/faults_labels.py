import json, sys
from mcap.stream_reader import StreamReader
from mcap.records import Metadata
labels, cut = {}, []
for path in sys.argv[1:]:
    try:
        for r in StreamReader(open(path, "rb")).records:
            if isinstance(r, Metadata) and r.name == "handful.trial":
                labels[r.metadata["trial_id"]] = r.metadata["label"]
    except Exception as e:
        cut.append(path)
print(json.dumps({"labels": labels, "cut": cut}))
