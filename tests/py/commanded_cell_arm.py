# Drives the commanded cell's arm as the UR manuals describe: plain
# URScript lines and def blocks written to the secondary interface
# (port 30002), the state read back with ur_rtde's RTDEReceiveInterface
# (PyPI ur-rtde) built with the host alone (port 30004).
import json, socket, sys, time
import rtde_receive

r = rtde_receive.RTDEReceiveInterface("127.0.0.1")


def send(text):
    s = socket.create_connection(("127.0.0.1", 30002))
    s.sendall(text.encode())
    s.close()


def still(get, timeout=20.0):
    """Waits until `get()` stops changing; returns it and the time taken."""
    t0 = time.time()
    last, same = get(), 0
    while time.time() - t0 < timeout:
        time.sleep(0.05)
        now = get()
        same = same + 1 if max(abs(a - b) for a, b in zip(now, last)) < 1e-9 else 0
        last = now
        if same >= 6:
            break
    return last, time.time() - t0


def fmt(v):
    return ", ".join("%.6f" % x for x in v)


phase = sys.argv[1]
out = {}
if phase == "up":
    q0, p0 = r.getActualQ(), r.getActualTCPPose()
    up = list(p0)
    up[2] += 0.15
    t0 = time.time()
    send("movel(p[%s], a=1.2, v=0.25)\n" % fmt(up))
    # Wait for the motion to start, then to end.
    while time.time() - t0 < 5 and abs(r.getActualTCPPose()[2] - p0[2]) < 1e-4:
        time.sleep(0.01)
    at, took = still(r.getActualTCPPose)
    out.update(q0=list(q0), p0=list(p0), target=up, at=list(at), took=took, q_at=list(r.getActualQ()))
    # Not a motion: refused, nothing moves.
    send("set_digital_out(1, True)\n")
    time.sleep(0.5)
    out["after_refused"] = list(r.getActualTCPPose())
    # A slow descent stopped halfway by stopl.
    down = list(at)
    down[2] -= 0.1
    send("movel(p[%s], a=0.5, v=0.05)\n" % fmt(down))
    time.sleep(1.0)
    send("stopl(2.0)\n")
    stopped, _ = still(r.getActualTCPPose)
    out.update(down=down, stopped=list(stopped))
elif phase == "back":
    q0 = json.loads(sys.argv[2])
    send("def home():\n  movej([%s], a=1.4, v=1.05)\nend\n" % fmt(q0))
    t0 = time.time()
    while time.time() - t0 < 5 and max(abs(a - b) for a, b in zip(r.getActualQ(), q0)) > 1e-3:
        time.sleep(0.02)
    at, _ = still(r.getActualQ)
    out.update(q=list(at))
r.disconnect()
print(json.dumps(out))
