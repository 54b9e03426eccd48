import json, sys, time, zenoh, jsonschema
endpoint, robot, schema_dir, want = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
hand = jsonschema.Draft202012Validator(json.load(open(schema_dir + "/handful.HandState.schema.json")))
event = jsonschema.Draft202012Validator(json.load(open(schema_dir + "/handful.TrialEvent.schema.json")))
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
got, encodings, attachments, errors = [], set(), set(), []
with zenoh.open(conf) as session:
    sub = session.declare_subscriber(f"handful/{robot}/hand/state")
    # The gateway has our subscription once it answers a query sent after
    # it (its stats): one session's messages keep their order.
    deadline = time.time() + 30
    while time.time() < deadline:
        if any(r.ok is not None for r in session.get(f"handful/{robot}/stats/**", timeout=2.0)):
            break
    else:
        sys.exit("the gateway never answered")
    print("subscribed", flush=True)
    deadline = time.time() + 60
    while len(got) < want and time.time() < deadline:
        s = sub.try_recv()
        if s is None:
            time.sleep(0.001)
            continue
        msg = json.loads(s.payload.to_bytes())
        errors += [e.message for e in hand.iter_errors(msg)]
        got.append(msg["seq"])
        encodings.add(str(s.encoding))
        attachments.add(s.attachment.to_bytes().decode() if s.attachment else "")
    # Bad input on our key: garbage, a wrong schema version, an oversized
    # payload, a NaN. The gateway must count and drop each, and go on.
    # Blocking congestion control: Zenoh's default for put drops what its
    # send queue cannot take (a 1 MiB payload on a loaded machine), and
    # the test counts every one at the gateway.
    key = f"handful/{robot}/hand/state"
    good = json.dumps(msg)
    block = zenoh.CongestionControl.BLOCK
    session.put(key, b"garbage", congestion_control=block)
    session.put(key, good, attachment=json.dumps({"schema": "handful.HandState/v99", "host": "py"}),
                congestion_control=block)
    session.put(key, b" " * ((1 << 20) + 1), congestion_control=block)
    session.put(key, good.replace(str(msg["seq"]), "NaN", 1), congestion_control=block)
    label = {"stamp_ns": time.time_ns(), "trial_id": 0, "phase": "label", "label": 2,
             "source": "operator", "object_kind": "ball", "pile_count": 0,
             "pre_grasp": {"spread": 0.0, "fingers": [0.0] * 3, "wrist_pose": [0.0] * 6}}
    errors += ["label: " + e.message for e in event.iter_errors(label)]
    session.put(f"handful/{robot}/trial/event", json.dumps(label), encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=block)
    time.sleep(1.0)
print(json.dumps({"received": len(got), "seq": got, "errors": errors[:5],
                  "encodings": sorted(encodings), "attachments": sorted(attachments),
                  "label": label}))
