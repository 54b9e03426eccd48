import json, sys, glob, jsonschema
for path in sorted(glob.glob(sys.argv[1] + "/*.schema.json")):
    schema = json.load(open(path))
    jsonschema.Draft202012Validator.check_schema(schema)
v = jsonschema.Draft202012Validator(json.load(open(sys.argv[1] + "/handful.ArmState.schema.json")))
good = {"stamp_ns": 1, "seq": 2, "q": [0]*6, "qd": [0]*6, "tcp_pose": [0]*6, "wrench": [0]*6}
assert v.is_valid(good), list(v.iter_errors(good))
assert not v.is_valid(dict(good, q=[0]*5))
assert not v.is_valid(dict(good, extra=1))
p = jsonschema.Draft202012Validator(json.load(open(sys.argv[1] + "/handful.PickRound.schema.json")))
round_ = {"stamp_ns": 1, "trial_id": 3, "protocol": "apt", "goal": 10, "per_round": 2,
          "policy": "closed-loop", "trial": 0, "round": 1, "want": 2, "held": 2,
          "carried": True, "transferred": 2, "lost": 0, "regrasps": 1, "releases": 0,
          "late_decisions": 0, "aborted": False, "trial_count": 4, "trial_done": False,
          "trial_success": False, "trial_stopped": "none"}
assert p.is_valid(round_), list(p.iter_errors(round_))
assert not p.is_valid(dict(round_, protocol="xyz"))
assert not p.is_valid(dict(round_, trial_stopped="tired"))
print("ok")
