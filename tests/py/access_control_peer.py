import json, sys, time, zenoh
cfg_file, endpoint, robot, overrides = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
conf = zenoh.Config.from_file(cfg_file)
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
for k, v in overrides.items():
    conf.insert_json5(k, json.dumps(v))
try:
    s = zenoh.open(conf)
except Exception as e:
    print(json.dumps({"opened": False, "error": str(e)}))
    sys.exit(0)
att = json.dumps({"schema": "handful.HandState/v1", "host": "intruder"}).encode()
hand = {"stamp_ns": 1, "seq": 0, "joints": [0.0] * 7, "strain": [0.0] * 3,
        "tactile": {"palm": [9.0] * 24, "f1": [9.0] * 24, "f2": [9.0] * 24, "f3": [9.0] * 24}}
for i in range(20):
    hand["seq"] = 900000 + i
    for key in ["handful/%s/hand/state" % robot, "handful/%s/**" % robot, "handful/**"]:
        s.put(key, json.dumps(hand), encoding=zenoh.Encoding.APPLICATION_JSON, attachment=att)
    time.sleep(0.02)
time.sleep(0.5)
s.close()
print(json.dumps({"opened": True}))
