import json, sys, glob, jsonschema
for path in sorted(glob.glob(sys.argv[1] + "/*.schema.json")):
    schema = json.load(open(path))
    jsonschema.Draft202012Validator.check_schema(schema)
v = jsonschema.Draft202012Validator(json.load(open(sys.argv[1] + "/handful.ArmState.schema.json")))
good = {"stamp_ns": 1, "seq": 2, "q": [0]*6, "qd": [0]*6, "tcp_pose": [0]*6, "wrench": [0]*6}
assert v.is_valid(good), list(v.iter_errors(good))
assert not v.is_valid(dict(good, q=[0]*5))
assert not v.is_valid(dict(good, extra=1))
print("ok")
