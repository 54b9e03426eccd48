import json, sys
from mcap.reader import make_reader
import rtde_receive
last = None
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(topics=["handful/" + sys.argv[2] + "/arm/state"]):
        last = json.loads(message.data)
r = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0, ["timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "actual_TCP_force"])
print(json.dumps({
    "last": last,
    "connected": r.isConnected(),
    "q": list(r.getActualQ()),
    "qd": list(r.getActualQd()),
    "tcp_pose": list(r.getActualTCPPose()),
    "wrench": list(r.getActualTCPForce()),
    "timestamp": r.getTimestamp(),
}))
r.disconnect()
