"""A rosbag2 bag of handful's export, read as ROS 2 users read one, against
the trial log it came from.

argv: the bag directory, the trial log. Reads the bag with rosbags' rosbag2
reader and CDR deserialiser, the standard types by rosbags' own ROS 2 Jazzy
definitions (not the bag's), handful_msgs by the definitions the bag
carries; and again with mcap-ros2-support's decoder, from the bag's
schemas. Compares every decoded value with the log's JSON messages.
Prints JSON: per topic the counts each reader decoded, and the mismatches.
"""

import json
import struct
import sys
from collections import defaultdict
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

bag, log = Path(sys.argv[1]), sys.argv[2]

# The log's messages by kind, in file order.
ours = defaultdict(list)
with open(log, "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
        if channel.message_encoding != "json" or not schema.name.startswith("handful."):
            continue
        robot, kind = channel.topic.split("/", 2)[1:]
        ours[(robot, kind.split("/")[0] + "/" + kind.split("/")[1])].append(json.loads(message.data))

typestore = get_typestore(Stores.ROS2_JAZZY)
counts = defaultdict(lambda: {"rosbags": 0, "mcap_ros2": 0})
problems = []
decoded = defaultdict(list)
with Reader(bag) as reader:
    custom = {}
    for c in reader.connections:
        if c.msgtype.startswith("handful_msgs/"):
            custom.update(get_types_from_msg(c.msgdef.data.split("=" * 80)[0], c.msgtype))
    typestore.register(custom)
    for c, t, raw in reader.messages():
        msg = typestore.deserialize_cdr(raw, c.msgtype)
        counts[c.topic]["rosbags"] += 1
        decoded[c.topic].append(msg)

with open(next(bag.glob("*.mcap")), "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    header_profile = r.get_header().profile
    for schema, channel, message, msg in r.iter_decoded_messages():
        counts[channel.topic]["mcap_ros2"] += 1


def close(a, b, what):
    if len(a) != len(b) or any(abs(x - y) > 1e-12 * max(1.0, abs(y)) for x, y in zip(a, b)):
        problems.append(f"{what}: {list(a)[:8]} against {list(b)[:8]}")


def stamp(m):
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


for (robot, kind), msgs in ours.items():
    ns = "/handful/" + robot.replace("-", "_")
    if kind == "hand/state":
        js = decoded[ns + "/hand/joint_states"]
        img = decoded[ns + "/hand/tactile"]
        strains = [decoded[ns + f"/hand/f{k}/strain"] for k in (1, 2, 3)]
        if not (len(js) == len(img) == len(msgs) and all(len(s) == len(msgs) for s in strains)):
            problems.append(f"{robot} hand: {len(msgs)} states, {len(js)} joint states, {len(img)} images")
            continue
        for h, j, im, *st in zip(msgs, js, img, *strains):
            if stamp(j) != h["stamp_ns"] or j.header.frame_id != "hand/palm":
                problems.append(f"hand stamp {stamp(j)} against {h['stamp_ns']}")
            close(j.position, h["joints"], "hand joints")
            if list(j.name) != ["spread", "f1_inner", "f1_outer", "f2_inner", "f2_outer", "f3_inner", "f3_outer"]:
                problems.append(f"hand joint names {list(j.name)}")
            for k, s in enumerate(st):
                close([s.wrench.torque.z], [h["strain"][k]], f"F{k + 1} strain")
                if s.header.frame_id != f"hand/f{k + 1}/outer":
                    problems.append(f"strain frame {s.header.frame_id}")
            cells = [v for pad in ("palm", "f1", "f2", "f3") for v in h["tactile"][pad]]
            got = struct.unpack(f"<{len(im.data) // 4}f", bytes(im.data))
            as_f32 = struct.unpack(f"<{len(cells)}f", struct.pack(f"<{len(cells)}f", *cells))
            if (im.height, im.width, im.encoding, im.step) != (4, 24, "32FC1", 96) or got != as_f32:
                problems.append(f"tactile image {im.height}x{im.width} {im.encoding}")
    elif kind == "arm/state":
        js = decoded[ns + "/arm/joint_states"]
        wr = decoded[ns + "/arm/wrench"]
        if not (len(js) == len(wr) == len(msgs)):
            problems.append(f"{robot} arm: {len(msgs)} states, {len(js)} joint states")
            continue
        for a, j, w in zip(msgs, js, wr):
            close(j.position, a["q"], "arm q")
            close(j.velocity, a["qd"], "arm qd")
            f, t = w.wrench.force, w.wrench.torque
            close([f.x, f.y, f.z, t.x, t.y, t.z], a["wrench"], "wrist wrench")
            if stamp(w) != a["stamp_ns"] or w.header.frame_id != "ur5e/flange":
                problems.append("wrench stamp or frame")
    elif kind == "trial/event":
        ev = decoded[ns + "/trial/event"]
        if len(ev) != len(msgs):
            problems.append(f"{robot} events: {len(msgs)} against {len(ev)}")
            continue
        for e, d in zip(msgs, ev):
            label = e["label"]
            want = (e["trial_id"], e["phase"], e["object_kind"], e["pile_count"], label is not None, label or 0)
            got = (d.trial_id, d.phase, d.object_kind, d.pile_count, d.labelled, d.label)
            if want != got:
                problems.append(f"event {got} against {want}")
            pg = e["pre_grasp"]
            close([d.spread, *d.fingers, *d.wrist_pose], [pg["spread"], *pg["fingers"], *pg["wrist_pose"]], "pre-grasp")
    elif kind == "estimate/count":
        es = decoded[ns + "/estimate/count"]
        if len(es) != len(msgs):
            problems.append(f"{robot} estimates: {len(msgs)} against {len(es)}")
            continue
        for e, d in zip(msgs, es):
            want = (e["trial_id"], e["hand_seq"], e["method"], e["model"], e["count"], e["decision"], e["valid"])
            got = (d.trial_id, d.hand_seq, d.method, d.model, d.count, d.decision, d.valid)
            if want != got:
                problems.append(f"estimate {got} against {want}")
            close(d.probs, e["probs"], "probs")
            close([d.expected], [e["expected"]], "expected")

print(
    json.dumps(
        {
            "profile": header_profile,
            "counts": counts,
            "ours": {f"{r}/{k}": len(v) for (r, k), v in ours.items()},
            "problems": problems[:20],
        }
    )
)
