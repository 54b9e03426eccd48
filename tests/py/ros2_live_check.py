# A ROS 2 user's view of `handful ros2`, with no ROS 2 installed: an
# eclipse-zenoh session (default config, the mirror's endpoint) watches
# rmw_zenoh's liveliness graph and data keys; rosbags (Jazzy's type store)
# checks each key's type hash and decodes every sample's CDR; the
# attachment is read with Zenoh's own deserialiser. Runs until stdin
# closes, then prints what it saw as JSON.
import json, math, sys, threading, time
import zenoh
from zenoh.ext import z_deserialize, Int64
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

endpoint, domain, robot, msg_dir = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4]
store = get_typestore(Stores.ROS2_JAZZY)
for name in ("TrialEvent", "CountEstimate"):
    text = open(f"{msg_dir}/{name}.msg").read()
    store.register(get_types_from_msg(text, f"handful_msgs/msg/{name}"))

def ros_type(dds):
    # sensor_msgs::msg::dds_::JointState_ -> sensor_msgs/msg/JointState
    pkg, kind, dds_, name = dds.split("::")
    assert dds_ == "dds_" and name.endswith("_"), dds
    return f"{pkg}/{kind}/{name[:-1]}"

lock = threading.Lock()
tokens, deleted, samples = {}, [], []

def on_token(s):
    with lock:
        k = str(s.key_expr)
        if s.kind == zenoh.SampleKind.PUT:
            tokens[k] = time.time()
        else:
            deleted.append(k)

def on_sample(s):
    att = s.attachment.to_bytes() if s.attachment is not None else None
    with lock:
        samples.append((str(s.key_expr), s.payload.to_bytes(), att))

conf = zenoh.Config()
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
with zenoh.open(conf) as session:
    lv = session.liveliness().declare_subscriber(f"@ros2_lv/{domain}/**", on_token, history=True)
    sub = session.declare_subscriber(f"{domain}/**", on_sample)
    # Once the mirror's session answers a query sent after our
    # subscriptions, it has them (one session's messages keep order).
    deadline = time.time() + 60
    while time.time() < deadline:
        if any(r.ok is not None for r in session.get(f"handful/{robot}/stats/**", timeout=2.0)):
            break
    else:
        sys.exit("the mirror never answered")
    print("subscribed", flush=True)
    sys.stdin.read()
    # The tokens go with the mirror's session: wait for their deletion.
    deadline = time.time() + 20
    while time.time() < deadline:
        with lock:
            if len(set(deleted)) >= len(tokens) > 0:
                break
        time.sleep(0.05)
    lv.undeclare()
    sub.undeclare()

errors = []
nodes, pubs = [], {}
for k in tokens:
    p = k.split("/")
    if p[0] != "@ros2_lv" or p[1] != domain:
        errors.append(f"token outside the domain: {k}")
        continue
    if p[5] == "NN":
        nodes.append({"namespace": p[7].replace("%", "/"), "name": p[8]})
    elif p[5] == "MP":
        if len(p) != 13:
            errors.append(f"{len(p)} parts: {k}")
            continue
        topic, ty, h = p[9].replace("%", "/"), ros_type(p[10]), p[11]
        if h != store.hash_rihs01(ty):
            errors.append(f"{topic}: hash {h} is not rosbags' {store.hash_rihs01(ty)}")
        pubs[topic] = {"type": ty, "hash": h, "qos": p[12], "entity": p[4]}
    else:
        errors.append(f"unexpected entity {p[5]}: {k}")

counts, seqs, gids, stamps = {}, {}, {}, {}
values = {"hand_names": None, "arm_names": None, "tactile": None, "phases": [], "labels": [],
          "estimates": 0, "decisions": 0, "strain_frames": set(), "nonfinite": 0}
for key, payload, att in samples:
    p = key.split("/")
    topic, dds, h = "/" + "/".join(p[1:-2]), p[-2], p[-1]
    ty = ros_type(dds)
    pub = pubs.get(topic)
    if pub is None or pub["type"] != ty or pub["hash"] != h:
        errors.append(f"a sample on {key} with no publisher token of its type")
        continue
    msg = store.deserialize_cdr(payload, ty)
    counts[topic] = counts.get(topic, 0) + 1
    if att is None:
        errors.append(f"{key}: no attachment")
        continue
    seq, ts, gid = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(att))
    seqs.setdefault(topic, []).append(seq)
    gids.setdefault(topic, set()).add(gid)
    header = getattr(msg, "header", None)
    stamp = header.stamp if header is not None else msg.stamp
    stamps.setdefault(topic, []).append(stamp.sec * 10**9 + stamp.nanosec)
    if ty == "sensor_msgs/msg/JointState":
        which = "hand_names" if "/hand/" in topic else "arm_names"
        values[which] = list(msg.name)
        if len(msg.position) != len(msg.name):
            errors.append(f"{topic}: {len(msg.position)} positions for {len(msg.name)} names")
        values["nonfinite"] += sum(not math.isfinite(x) for x in msg.position)
    elif ty == "sensor_msgs/msg/Image":
        values["tactile"] = [msg.height, msg.width, msg.encoding, len(msg.data), msg.step]
    elif ty == "geometry_msgs/msg/WrenchStamped":
        values["strain_frames"].add(msg.header.frame_id)
    elif ty == "handful_msgs/msg/TrialEvent":
        values["phases"].append(msg.phase)
        if msg.labelled:
            values["labels"].append(msg.label)
    elif ty == "handful_msgs/msg/CountEstimate":
        values["estimates"] += 1
        values["decisions"] += int(msg.decision)
        if abs(sum(msg.probs) - 1.0) > 1e-6:
            errors.append(f"estimate probabilities sum to {sum(msg.probs)}")
for topic, s in seqs.items():
    if s != list(range(1, len(s) + 1)):
        errors.append(f"{topic}: sequence numbers not 1..{len(s)}")
    if len(gids[topic]) != 1 or len(next(iter(gids[topic]))) != 16:
        errors.append(f"{topic}: not one 16-byte GID")
all_gids = [next(iter(g)) for g in gids.values()]
values["strain_frames"] = sorted(values["strain_frames"])
print(json.dumps({
    "errors": errors,
    "nodes": nodes,
    "publishers": pubs,
    "deleted": len(set(deleted)),
    "tokens": len(tokens),
    "counts": counts,
    "distinct_gids": len(set(all_gids)) == len(all_gids),
    # Readings and events in stamp order (an estimate carries the stamp of
    # the hand state it estimates, and a decision can follow later ones).
    "unordered": sorted(t for t, s in stamps.items()
                        if s != sorted(s) and not t.endswith("/estimate/count")),
    "values": values,
}))
