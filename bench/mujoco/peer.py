#!/usr/bin/env python3
"""A MuJoCo peer of handful's simulator: the same bin, pile, hand and trial
protocol as `handful sim sweep`, timed the same way, with the same
joint-range figure on the closed frames. A benchmark script, not part of
the product; see README.md in this directory for what is the same and
what differs.

    peer.py --handful /path/to/handful --piles 2 --threads 2 --json
"""

import argparse
import json
import math
import subprocess
import sys
import time
from multiprocessing import Pool

import numpy as np
import mujoco

# --- Constants that `handful sim config` does not print (same values as
# the Rust sources named).

# core/src/hand.rs, JointLimits::default(), degrees.
SPREAD_RANGE_DEG = (0.0, 180.0)
INNER_RANGE_DEG = (0.0, 140.0)
OUTER_RANGE_DEG = (0.0, 48.0)
# core/src/hand.rs, FingerDrive::default().
INNER_RATIO = 125.0
OUTER_RATIO = 375.0
BREAKAWAY_TORQUE = 0.5
# bridge/src/sim/hand.rs: consecutive steps at the torque limit that make a
# stall or a breakaway.
BLOCKED_STEPS = 2
# bridge/src/sim/config.rs.
GRAVITY = 9.81
# bridge/src/sim/sweep.rs, SweepRequest::default_grid() and the CLI's seed.
GRID_SPREADS_DEG = [0.0, 40.0, 80.0, 120.0, 160.0]
GRID_FINGERS_DEG = [30.0, 45.0, 60.0, 75.0, 90.0]
DEFAULT_SEED = 100

LINKS = ["palm", "f1_inner", "f1_outer", "f2_inner", "f2_outer", "f3_inner", "f3_outer"]
FINGER_JOINTS = LINKS[1:]

# Huge inertia on a degree of freedom makes it immovable by contacts: how
# the palm is moved kinematically and how frozen balls stay put (MuJoCo
# cannot turn a body static at run time).
IMMOVABLE_ARMATURE = 1e6

# Collision bits: a live ball meets everything; the hand, frozen balls and
# the bin meet live balls and the hand, never themselves or each other
# (as rapier skips fixed-fixed pairs and our hand's links ignore each
# other).
BIT_BALL, BIT_HAND, BIT_FROZEN, BIT_BIN = 1, 2, 4, 8
COLLIDE = {
    BIT_BALL: BIT_BALL | BIT_HAND | BIT_FROZEN | BIT_BIN,
    BIT_HAND: BIT_BALL | BIT_FROZEN | BIT_BIN,
    BIT_FROZEN: BIT_BALL | BIT_HAND,
    BIT_BIN: BIT_BALL | BIT_HAND,
}


# ---------------------------------------------------------------- inputs

def run_json(cmd):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def sim_config(handful):
    return run_json([handful, "sim", "config"])


def hand_links(handful, joints_deg):
    """Link frames (hand frame) and boxes from our forward kinematics."""
    arg = ",".join(f"{v:.17g}" for v in joints_deg)
    return run_json([handful, "model", "hand", "--deg", "--joints=" + arg, "--json"])["links"]


def wxyz(xyzw):
    x, y, z, w = xyzw
    return np.array([w, x, y, z])


def quat_conj(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_mul(a, b):
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def quat_rotate(q, v):
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, float), q)
    return out


def hand_quat(yaw):
    """Palm down with a yaw: Rz(yaw) * Ry(pi), as Simulator::hand_pose."""
    rz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    ry = np.array([0.0, 0.0, 1.0, 0.0])
    return quat_mul(rz, ry)


def finger_frames(handful, spread_deg):
    """Body frames for MJCF at zero link angles: each inner link relative
    to the palm (the hand frame), each outer link relative to its inner
    link; and every link's box."""
    links = {l["name"]: l for l in hand_links(handful, [spread_deg] + [0.0] * 6)}
    frames = {}
    for f in ("f1", "f2", "f3"):
        inner, outer = links[f + "_inner"], links[f + "_outer"]
        qi, qo = wxyz(inner["orientation"]), wxyz(outer["orientation"])
        pi, po = np.array(inner["position"]), np.array(outer["position"])
        frames[f + "_inner"] = (pi, qi)
        frames[f + "_outer"] = (quat_rotate(quat_conj(qi), po - pi), quat_mul(quat_conj(qi), qo))
    boxes = {n: (np.array(l["box_centre"]), np.array(l["box_half_extents"])) for n, l in links.items()}
    return frames, boxes


# ----------------------------------------------------------------- model

def fmt(v):
    return " ".join(f"{x:.10g}" for x in np.atleast_1d(v))


def build_mjcf(cfg, hand=None, opts=None):
    """The bin, the pile's balls and (when `hand` is given: frames and boxes
    of one spread) the hand on a vertical slide. `opts`: MuJoCo's own
    settings (contact time constant, solver)."""
    opts = opts or {}
    bin_, pile, phys, drive = cfg["bin"], cfg["pile"], cfg["physics"], cfg["drive"]
    obj = pile["object"]
    dt = phys["dt"]
    # MuJoCo cannot take our 300 Hz contacts at this step: the stiffest it
    # allows (refsafe) is a time constant of two steps.
    tc = opts.get("timeconst") or 2 * dt
    solver = opts.get("solver", "Newton")
    r = obj["size"] / 2
    # MuJoCo takes the higher-priority geom's friction; rapier averages
    # the two (its default rule). So the bin and the hand carry the
    # average with the ball's friction, the ball its own (ball-ball).
    f_ball = obj["friction"]
    f_bin = (bin_["friction"] + f_ball) / 2
    f_link = (drive["friction"] + f_ball) / 2
    ox, oy, oz = bin_["origin"]
    ix, iy, iz = bin_["inner"]
    t = bin_["wall_thickness"]

    def bits(b):
        return f'contype="{b}" conaffinity="{COLLIDE[b]}"'

    x = []
    x.append('<mujoco model="handful-peer">')
    x.append('<compiler angle="radian" autolimits="true"/>')
    # implicitfast: the drive's and the links' damping are integrated
    # implicitly (MuJoCo's recommended integrator for stiff actuators).
    x.append(f'<option timestep="{dt}" gravity="0 0 {-GRAVITY}" integrator="implicitfast" '
             f'solver="{solver}"/>')
    x.append('<default>')
    x.append(f'<geom condim="3" solref="{tc} 1"/>')
    x.append(f'<joint solreflimit="{tc} 1"/>')
    x.append('</default>')
    x.append('<worldbody>')
    # Balls first: their qpos and dofs then come first in every model, so
    # a pile moves between the drop model and the trial models as is.
    for i in range(pile["count"]):
        x.append(f'<body name="ball{i}" pos="0 0 {1 + i}"><freejoint/>'
                 f'<geom type="sphere" size="{r}" mass="{obj["mass"]}" friction="{f_ball}" '
                 f'{bits(BIT_BALL)}/></body>')
    # The table is the bin's floor (a box, as ours).
    statics = [((1.0, 1.0, 0.05), (ox, oy, oz - 0.05))]
    statics += [
        ((t / 2, iy / 2 + t, iz / 2), (ox - ix / 2 - t / 2, oy, oz + iz / 2)),
        ((t / 2, iy / 2 + t, iz / 2), (ox + ix / 2 + t / 2, oy, oz + iz / 2)),
        ((ix / 2, t / 2, iz / 2), (ox, oy - iy / 2 - t / 2, oz + iz / 2)),
        ((ix / 2, t / 2, iz / 2), (ox, oy + iy / 2 + t / 2, oz + iz / 2)),
    ]
    for half, c in statics:
        x.append(f'<geom type="box" size="{fmt(half)}" pos="{fmt(c)}" friction="{f_bin}" '
                 f'priority="1" {bits(BIT_BIN)}/>')
    if hand is not None:
        frames, boxes = hand
        q = hand_quat(0.0)
        # The slide's axis is world +z in the palm's (palm-down) frame.
        axis = quat_rotate(quat_conj(q), [0, 0, 1])
        masses = {"palm": drive["palm_mass"], "inner": drive["inner_mass"], "outer": drive["outer_mass"]}

        def box(name, mass):
            c, h = boxes[name]
            return (f'<geom name="{name}" type="box" size="{fmt(h)}" pos="{fmt(c)}" mass="{mass}" '
                    f'friction="{f_link}" priority="2" {bits(BIT_HAND)}/>')

        # Gravity on the hand is compensated, as ours (gravcomp).
        x.append(f'<body name="palm" pos="{ox} {oy} 0" quat="{fmt(q)}" gravcomp="1">')
        x.append(f'<joint name="lift" type="slide" axis="{fmt(axis)}" armature="{IMMOVABLE_ARMATURE}"/>')
        x.append(box("palm", masses["palm"]))
        lim_i = [math.radians(v) for v in INNER_RANGE_DEG]
        lim_o = [math.radians(v) for v in OUTER_RANGE_DEG]
        for f in ("f1", "f2", "f3"):
            for part, lim in (("inner", lim_i), ("outer", lim_o)):
                name = f"{f}_{part}"
                p, qq = frames[name]
                x.append(f'<body name="{name}" pos="{fmt(p)}" quat="{fmt(qq)}" gravcomp="1">')
                x.append(f'<joint name="{name}" type="hinge" axis="0 0 1" limited="true" '
                         f'range="{lim[0]:.12g} {lim[1]:.12g}" damping="{drive["link_damping"]}"/>')
                x.append(box(name, masses[part]))
            x.append('</body></body>')
        x.append('</body>')
    x.append('</worldbody>')
    if hand is not None:
        # The drive train's spring and damper between the worm and the
        # link, as rapier's force-based joint motor:
        # tau = k (worm - q) + c (worm_speed - qdot), |tau| <= hold torque;
        # ctrl carries k worm + c worm_speed.
        k, c = drive["motor_stiffness"], drive["motor_damping"]
        ht = drive["hold_torque"]
        x.append('<actuator>')
        for name in FINGER_JOINTS:
            x.append(f'<general name="{name}" joint="{name}" gainprm="1" biastype="affine" biasprm="0 {-k} {-c}" '
                     f'forcelimited="true" forcerange="{-ht} {ht}"/>')
        x.append('</actuator>')
    x.append('</mujoco>')
    return "\n".join(x)


class Scene:
    """A compiled model and the indices the trials use."""

    def __init__(self, cfg, hand=None, opts=None):
        self.cfg = cfg
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(cfg, hand, opts))
        m = self.model
        n = cfg["pile"]["count"]
        self.n = n
        self.ball_geoms = np.array([m.body(f"ball{i}").geomadr[0] for i in range(n)])
        self.geom_ball = {int(g): i for i, g in enumerate(self.ball_geoms)}
        mass = cfg["pile"]["object"]["mass"]
        r = cfg["pile"]["object"]["size"] / 2
        # Air drag as rapier's damping (per unit mass and inertia).
        phys = cfg["physics"]
        self.drag = np.tile([mass * phys["linear_damping"]] * 3
                            + [0.4 * mass * r * r * phys["angular_damping"]] * 3, n)
        if hand is not None:
            self.hand_geoms = np.array([m.geom(name).id for name in LINKS])
            self.slide = m.joint("lift").qposadr[0]
            self.slide_dof = m.joint("lift").dofadr[0]
            self.hinge_q = np.array([m.joint(j).qposadr[0] for j in FINGER_JOINTS])
            self.hinge_v = np.array([m.joint(j).dofadr[0] for j in FINGER_JOINTS])
            self.actuators = np.array([m.actuator(j).id for j in FINGER_JOINTS])


def set_frozen(scene, frozen):
    """Frozen balls: immovable (armature) and colliding only with live
    balls and the hand."""
    m = scene.model
    for i, fz in enumerate(frozen):
        b = BIT_FROZEN if fz else BIT_BALL
        g = scene.ball_geoms[i]
        m.geom_contype[g] = b
        m.geom_conaffinity[g] = COLLIDE[b]
    arm = np.repeat(np.where(frozen, IMMOVABLE_ARMATURE, 0.0), 6)
    m.dof_armature[: 6 * scene.n] = arm


# ------------------------------------------------------------------ pile

def drop_pile(cfg, seed, opts=None):
    """Drops the balls from a jittered grid (as SimWorld::drop_pile, with
    numpy's generator instead of ChaCha8) and lets them settle."""
    scene = Scene(cfg, None, opts)
    m, d = scene.model, mujoco.MjData(scene.model)
    bin_, pile = cfg["bin"], cfg["pile"]
    size = pile["object"]["size"]
    n = pile["count"]
    rng = np.random.default_rng(seed)
    pitch = size * 1.25
    nx = max(1, int(math.floor((bin_["inner"][0] - size) / pitch)))
    ny = max(1, int(math.floor((bin_["inner"][1] - size) / pitch)))
    x0 = bin_["origin"][0] - (nx - 1) * pitch / 2
    y0 = bin_["origin"][1] - (ny - 1) * pitch / 2
    jitter = (pitch - size) / 2 * 0.9
    floor = bin_["origin"][2]
    for i in range(n):
        layer, cell = divmod(i, nx * ny)
        p = [x0 + (cell % nx) * pitch + rng.uniform(-jitter, jitter),
             y0 + (cell // nx) * pitch + rng.uniform(-jitter, jitter),
             floor + size + layer * pitch + rng.uniform(0, size)]
        axis = rng.uniform(-1, 1, 3) * math.pi
        q = np.zeros(4)
        mujoco.mju_axisAngle2Quat(q, axis / (np.linalg.norm(axis) or 1), np.linalg.norm(axis))
        d.qpos[7 * i: 7 * i + 7] = np.concatenate([p, q])
        d.qvel[6 * i: 6 * i + 3] = [rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0)]
    # Our arrangement lets balls of neighbouring layers start overlapping
    # (rapier pushes them apart gently); counted, as MuJoCo's push can be
    # strong enough to throw a ball over a wall.
    start = d.qpos[: 7 * n].reshape(n, 7)[:, :3]
    gap = np.linalg.norm(start[:, None] - start[None], axis=2)[np.triu_indices(n, 1)] - size
    dt = cfg["physics"]["dt"]
    check_every = 25
    t = 0.0
    while True:
        for _ in range(check_every):
            d.qfrc_applied[: 6 * n] = -scene.drag * d.qvel[: 6 * n]
            mujoco.mj_step(m, d)
        t += dt * check_every
        speeds = np.linalg.norm(d.qvel[: 6 * n].reshape(n, 6)[:, :3], axis=1)
        if (t > 0.3 and speeds.max() < pile["settle_speed"]) or t >= pile["max_settle_time"]:
            break
    qpos = d.qpos[: 7 * n].copy()
    xyz = qpos.reshape(n, 7)[:, :3]
    inside = ((np.abs(xyz[:, 0] - bin_["origin"][0]) < bin_["inner"][0] / 2)
              & (np.abs(xyz[:, 1] - bin_["origin"][1]) < bin_["inner"][1] / 2))
    return {
        "seed": seed,
        "qpos": qpos.tolist(),
        "settle_seconds": t,
        "settled": bool(speeds.max() < pile["settle_speed"]),
        "max_speed": float(speeds.max()),
        "max_speed_in_bin": float(speeds[inside].max()),
        "outside_bin": int((~inside).sum()),
        "overlapping_at_drop": int((gap < 0).sum()),
        "deepest_overlap_at_drop": float(max(0.0, -gap.min())),
        "top_z": top_z(xyz[:, 2], size / 2, floor),
    }


def top_z(z, half, floor):
    """The 90th percentile of the balls' tops (PileSnapshot::top_z)."""
    tops = np.sort(z + half)
    if len(tops) == 0:
        return floor
    return float(tops[int(round((len(tops) - 1) * 0.9))])


# ----------------------------------------------------------------- drive

class Drive:
    """The worm drives, as bridge/src/sim/hand.rs: each link is sprung to a
    worm position that moves only while its motor drives it; the
    TorqueSwitch slips when the inner link's drive carries the breakaway
    torque, the motor stalls when the outer link's drive carries the stall
    torque (or a link reaches its stop)."""

    def __init__(self, cfg, joints):
        dr = cfg["drive"]
        self.dt = cfg["physics"]["dt"]
        self.k, self.c = dr["motor_stiffness"], dr["motor_damping"]
        self.speed = dr["close_speed"]
        self.stall = dr["stall_torque"]
        self.ratio = INNER_RATIO / OUTER_RATIO
        self.max = [math.radians(INNER_RANGE_DEG[1]), math.radians(OUTER_RANGE_DEG[1])]
        self.min = [math.radians(INNER_RANGE_DEG[0]), math.radians(OUTER_RANGE_DEG[0])]
        # joints: inner, outer of F1, F2, F3 (rad).
        self.worms = [[joints[2 * f], joints[2 * f + 1]] for f in range(3)]
        self.mode = "hold"
        self.engage()
        self.ctrl = np.zeros(6)

    def engage(self):
        self.broken = [False] * 3
        self.stalled = [False] * 3
        self.blocked = [[0, 0] for _ in range(3)]

    def close(self):
        self.engage()
        self.mode = "close"

    def hold(self):
        self.mode = "hold"

    def all_stalled(self):
        return all(self.stalled)

    def speeds(self, f):
        if self.mode == "hold" or self.stalled[f]:
            return [0.0, 0.0]
        if self.broken[f]:
            return [0.0, self.speed * (1 + self.ratio)]
        return [self.speed, self.speed * self.ratio]

    def step(self, q):
        """Before a physics step, with the links' angles after the last one:
        stalls and breakaways, then the worms and the actuators' controls."""
        if self.mode == "close":
            for f in range(3):
                if self.stalled[f]:
                    continue
                if self.blocked[f][1] >= BLOCKED_STEPS:
                    self.stalled[f] = True
                elif not self.broken[f] and self.blocked[f][0] >= BLOCKED_STEPS:
                    self.broken[f] = True
                    self.blocked[f] = [0, 0]
        for f in range(3):
            v2 = self.speeds(f)
            limits = [self.stall if self.broken[f] else BREAKAWAY_TORQUE, self.stall]
            for n in range(2):
                v = v2[n]
                worm = self.worms[f][n]
                if v != 0:
                    torque = self.k * (worm - q[2 * f + n]) * math.copysign(1, v)
                    target = min(max(worm + v * self.dt, self.min[n]), self.max[n])
                    if v > 0 and worm >= self.max[n] - 1e-9:
                        self.blocked[f][n] = BLOCKED_STEPS
                    elif torque >= limits[n]:
                        self.blocked[f][n] += 1
                    else:
                        self.blocked[f][n] = 0
                        self.worms[f][n] = target
                else:
                    self.blocked[f][n] = 0
                moving = (self.worms[f][n] - worm) / self.dt
                self.ctrl[2 * f + n] = self.k * self.worms[f][n] + self.c * moving
        return self.ctrl


# ----------------------------------------------------------------- trial

def preshape(spread_deg, finger_deg):
    """Spread and the six link angles (rad) of a pre-grasp: the outer links
    coupled 1:3 (bridge/src/sim/hand.rs, preshape)."""
    inner = math.radians(finger_deg)
    outer = min(max(inner * INNER_RATIO / OUTER_RATIO, math.radians(OUTER_RANGE_DEG[0])),
                math.radians(OUTER_RANGE_DEG[1]))
    return math.radians(spread_deg), [inner, outer] * 3


def box_corners(scene, d):
    """World corners of the hand's boxes."""
    m = scene.model
    out = []
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for g in scene.hand_geoms:
        half = m.geom_size[g]
        out.append(d.geom_xpos[g] + (signs * half) @ d.geom_xmat[g].reshape(3, 3).T)
    return np.vstack(out)


def probe(scene, d):
    """How far the hand reaches below its frame (SimHand::probe_clearance)."""
    return float(box_corners(scene, d)[:, 2].min() - d.qpos[scene.slide])


def place(scene, d, z, links):
    d.qpos[scene.slide] = z
    d.qpos[scene.hinge_q] = links
    mujoco.mj_kinematics(scene.model, d)


def contact_forces(scene, d):
    """Geom pairs pressing on each other in the last step."""
    m = scene.model
    f6 = np.zeros(6)
    pairs = []
    for i in range(d.ncon):
        mujoco.mj_contactForce(m, d, i, f6)
        if f6[0] > 0:
            pairs.append((int(d.contact.geom1[i]), int(d.contact.geom2[i]), float(d.contact.dist[i])))
    return pairs


def held_balls(scene, d):
    """Balls touching the hand with a pressing contact, or pressing on a
    ball that is, and so on (Run::held); and the deepest hand-ball
    penetration, m."""
    hand = set(int(g) for g in scene.hand_geoms)
    touching, links, deepest = set(), {}, 0.0
    for g1, g2, dist in contact_forces(scene, d):
        b1, b2 = scene.geom_ball.get(g1), scene.geom_ball.get(g2)
        if b1 is not None and g2 in hand:
            touching.add(b1)
            deepest = max(deepest, -dist)
        elif b2 is not None and g1 in hand:
            touching.add(b2)
            deepest = max(deepest, -dist)
        elif b1 is not None and b2 is not None:
            links.setdefault(b1, []).append(b2)
            links.setdefault(b2, []).append(b1)
    held = set(touching)
    queue = list(touching)
    while queue:
        i = queue.pop()
        for j in links.get(i, []):
            if j not in held:
                held.add(j)
                queue.append(j)
    return sorted(touching), sorted(held), deepest


class Trial:
    PHASES = ["approach", "close", "lift", "hold"]

    def __init__(self, scene, cfg):
        self.scene, self.cfg = scene, cfg
        self.d = mujoco.MjData(scene.model)
        self.dt = cfg["physics"]["dt"]
        self.steps = 0
        self.physics_seconds = 0.0
        self.phase = 0
        self.phase_time = [[0.0, 0] for _ in self.PHASES]

    def step_to(self, z_new):
        """One physics step with the palm moving to z_new (kinematically:
        the slide's velocity carries it there in the step)."""
        s, d = self.scene, self.d
        d.ctrl[s.actuators] = self.drive.step(d.qpos[s.hinge_q])
        d.qpos[s.slide] = self.z
        d.qvel[s.slide_dof] = (z_new - self.z) / self.dt
        n6 = 6 * s.n
        d.qvel[: n6][self.frozen_dofs] = 0.0
        d.qpos[self.frozen_qpos] = self.pinned
        d.qfrc_applied[:n6] = -s.drag * d.qvel[:n6]
        t = time.perf_counter()
        mujoco.mj_step(s.model, d)
        took = time.perf_counter() - t
        self.physics_seconds += took
        self.phase_time[self.phase][0] += took
        self.phase_time[self.phase][1] += 1
        self.steps += 1
        self.z = z_new

    def freeze(self, frozen):
        s = self.scene
        self.frozen = frozen
        set_frozen(s, frozen)
        self.frozen_dofs = np.repeat(frozen, 6)
        fq = np.repeat(frozen, 7)
        self.frozen_qpos = np.nonzero(fq)[0]
        self.pinned = self.d.qpos[self.frozen_qpos].copy()

    def run(self, pile, spread_deg, finger_deg, plan):
        """The protocol of Simulator::run_trial with its default plan."""
        cfg, s, d, dt = self.cfg, self.scene, self.d, self.dt
        wall = time.perf_counter()
        prot, phys = cfg["protocol"], cfg["physics"]
        obj = cfg["pile"]["object"]
        half = obj["size"] / 2
        top = pile["top_z"]
        start_z = top + prot["approach_clearance"] - plan["probe"]
        bottom_z = plan["bottom_z"]
        lift_z = bottom_z + prot["lift_height"]
        # Restore the pile at rest; freeze what is far from the grasp axis.
        mujoco.mj_resetData(s.model, d)
        d.qpos[: 7 * s.n] = pile["qpos"]
        xy = np.array(pile["qpos"]).reshape(s.n, 7)[:, :2]
        ox, oy = cfg["bin"]["origin"][:2]
        frozen = np.hypot(xy[:, 0] - ox, xy[:, 1] - oy) > phys["freeze_radius"]
        self.freeze(frozen)
        live = int((~frozen).sum())
        _, links = preshape(spread_deg, finger_deg)
        self.drive = Drive(cfg, links)
        self.z = start_z
        d.qpos[s.slide] = start_z
        d.qpos[s.hinge_q] = links
        mujoco.mj_forward(s.model, d)

        # Approach straight down, close until every finger stalls.
        self.phase = 0
        z = start_z
        while z > bottom_z:
            z = max(z - prot["descend_speed"] * dt, bottom_z)
            self.step_to(z)
        self.drive.close()
        self.phase = 1
        for _ in range(math.ceil(cfg["drive"]["max_close_time"] / dt)):
            if self.drive.all_stalled():
                break
            self.step_to(z)
        self.drive.hold()
        closed = [math.radians(spread_deg)] + d.qpos[s.hinge_q].tolist()
        touching, _, deepest = held_balls(s, d)
        stalled = sum(self.drive.stalled)

        # Lift; once the hand is one ball clear of the pile top, freeze the
        # pile below its top; hold still.
        self.phase = 2
        clear_z = top + obj["size"] - probe(s, d)
        pile_frozen = not phys["freeze_cleared_pile"]
        while z < lift_z:
            z = min(z + prot["lift_speed"] * dt, lift_z)
            self.step_to(z)
            if not pile_frozen and z >= clear_z:
                below = d.qpos[: 7 * s.n].reshape(s.n, 7)[:, 2] < top - half
                self.freeze(self.frozen | below)
                pile_frozen = True
        self.phase = 3
        for _ in range(math.ceil(prot["hold_time"] / dt)):
            self.step_to(z)
        _, held, _ = held_balls(s, d)
        return {
            "label": len(held),
            "in_contact_before_lift": len(touching),
            "closed_joints": closed,
            "fingers_stalled": stalled,
            "penetration_closed_m": deepest,
            "sim_seconds": self.steps * dt,
            "wall_seconds": time.perf_counter() - wall,
            "physics_seconds": self.physics_seconds,
            "phases": self.phase_time,
            "steps": self.steps,
            "live_objects": live,
        }


def plan_of(scene, cfg, spread_deg, finger_deg):
    """The depth and the bin check of Simulator::check_plan: the hand's
    reach below its frame, the bottom height, whether it fits the bin."""
    d = mujoco.MjData(scene.model)
    _, links = preshape(spread_deg, finger_deg)
    place(scene, d, 0.0, links)
    reach = probe(scene, d)
    b = cfg["bin"]
    bottom_z = b["origin"][2] + cfg["protocol"]["floor_clearance"] - reach
    place(scene, d, bottom_z, links)
    c = box_corners(scene, d)
    rim = b["origin"][2] + b["inner"][2]
    out = ((np.abs(c[:, 0] - b["origin"][0]) > b["inner"][0] / 2)
           | (np.abs(c[:, 1] - b["origin"][1]) > b["inner"][1] / 2)) & (c[:, 2] < rim)
    return {"probe": reach, "bottom_z": bottom_z, "fits": not bool(out.any())}


# --------------------------------------------------------------- workers

WORKER = {}


def worker_init(cfg, hands, opts):
    WORKER["cfg"] = cfg
    WORKER["hands"] = hands
    WORKER["opts"] = opts
    WORKER["scenes"] = {}


def scene_for(spread_deg):
    """One compiled model per spread per worker (the spread is fixed
    during a trial, in ours too)."""
    sc = WORKER["scenes"]
    if spread_deg not in sc:
        sc[spread_deg] = Scene(WORKER["cfg"], WORKER["hands"][spread_deg], WORKER["opts"])
    return sc[spread_deg]


def run_job(job):
    pile, spread_deg, finger_deg = job
    cfg = WORKER["cfg"]
    scene = scene_for(spread_deg)
    plan = plan_of(scene, cfg, spread_deg, finger_deg)
    deepest = pile["top_z"] - (cfg["bin"]["origin"][2] + cfg["protocol"]["floor_clearance"])
    if not plan["fits"] or deepest < 0:
        return None
    out = Trial(scene, cfg).run(pile, spread_deg, finger_deg, plan)
    out["spread_deg"], out["finger_deg"], out["pile_seed"] = spread_deg, finger_deg, pile["seed"]
    return out


# ------------------------------------------------------------- figures

def range_tally(closed_frames):
    """RangeTally over closed frames: each reading against its range."""
    ranges = [SPREAD_RANGE_DEG] + [INNER_RANGE_DEG, OUTER_RANGE_DEG] * 3
    frames = b1 = b3 = 0
    worst = 0.0
    for joints in closed_frames:
        # How far the reading furthest outside its range lies outside it
        # (JointLimits::beyond; NaN counts as infinitely far).
        deg = 0.0
        for v, (lo, hi) in zip(joints, ranges):
            v = math.degrees(v)
            out = math.inf if math.isnan(v) else max(lo - v, v - hi, 0.0)
            deg = max(deg, out)
        frames += 1
        b1 += deg > 1.0
        b3 += deg > 3.0
        worst = max(worst, deg)
    return {
        "frames": frames,
        "beyond_1deg": b1,
        "beyond_3deg": b3,
        "worst_deg": worst,
        "within_1deg": 1.0 if frames == 0 else 1.0 - b1 / frames,
    }


def check_kinematics(handful, cfg, hands):
    """MuJoCo's link frames against our forward kinematics at one
    pre-shape with every joint off zero: the model is our hand."""
    spread = GRID_SPREADS_DEG[1]
    joints = [spread, 52.0, 17.0, 61.0, 20.0, 73.0, 24.0]
    ours = {l["name"]: l for l in hand_links(handful, joints)}
    scene = Scene(cfg, hands[spread])
    d = mujoco.MjData(scene.model)
    place(scene, d, 0.0, [math.radians(v) for v in joints[1:]])
    palm_p = d.xpos[scene.model.body("palm").id]
    palm_q = d.xquat[scene.model.body("palm").id]
    worst = 0.0
    for name in FINGER_JOINTS:
        b = scene.model.body(name).id
        p = quat_rotate(quat_conj(palm_q), d.xpos[b] - palm_p)
        q = quat_mul(quat_conj(palm_q), d.xquat[b])
        dq = abs(abs(float(np.dot(q, wxyz(ours[name]["orientation"])))) - 1)
        worst = max(worst, float(np.abs(p - ours[name]["position"]).max()), dq)
    if worst > 1e-9:
        sys.exit(f"peer.py: MuJoCo's link frames differ from `handful model hand` by {worst:g}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--handful", default="handful", help="the handful binary (default: on PATH)")
    ap.add_argument("--piles", type=int, default=4, help="fresh piles; every pre-grasp runs on each")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="pile i is seeded seed + i")
    ap.add_argument("--threads", type=int, default=2, help="worker processes")
    ap.add_argument("--contact-timeconst", type=float, default=None,
                    help="MuJoCo solref time constant of contacts and joint limits, s "
                         "(default: 2 dt, the stiffest MuJoCo allows at the step)")
    ap.add_argument("--solver", default="Newton", choices=["Newton", "CG", "PGS"],
                    help="MuJoCo's constraint solver (default: MuJoCo's default, Newton)")
    ap.add_argument("--json", action="store_true", help="print JSON")
    ap.add_argument("--trials-out", help="write every trial's outcome here (JSON)")
    args = ap.parse_args()
    if args.piles < 1 or args.threads < 1:
        sys.exit("peer.py: --piles and --threads must be at least 1")

    cfg = sim_config(args.handful)
    hands = {s: finger_frames(args.handful, s) for s in GRID_SPREADS_DEG}
    check_kinematics(args.handful, cfg, hands)
    opts = {"timeconst": args.contact_timeconst, "solver": args.solver}

    wall = time.perf_counter()
    piles = [drop_pile(cfg, args.seed + i, opts) for i in range(args.piles)]
    drop_seconds = (time.perf_counter() - wall) / args.piles
    jobs = [(p, s, f) for p in piles for s in GRID_SPREADS_DEG for f in GRID_FINGERS_DEG]

    t = time.perf_counter()
    if args.threads == 1:
        worker_init(cfg, hands, opts)
        results = [run_job(j) for j in jobs]
    else:
        with Pool(args.threads, initializer=worker_init, initargs=(cfg, hands, opts)) as pool:
            results = pool.map(run_job, jobs, chunksize=1)
    run_wall = time.perf_counter() - t

    ok = [r for r in results if r is not None]
    n = len(ok)
    hist = [0] * 5
    for r in ok:
        hist[min(r["label"], 4)] += 1
    sim_seconds = sum(r["sim_seconds"] for r in ok)
    physics = sum(r["physics_seconds"] for r in ok)
    trial_wall = sum(r["wall_seconds"] for r in ok)
    phase_t = [sum(r["phases"][k][0] for r in ok) for k in range(4)]
    phase_n = [sum(r["phases"][k][1] for r in ok) for k in range(4)]
    pen = [r["penetration_closed_m"] for r in ok]
    m = mujoco.MjModel.from_xml_string(build_mjcf(cfg, hands[0.0], opts))
    report = {
        "simulator": f"mujoco {mujoco.__version__}",
        "objects": cfg["pile"]["object"]["kind"],
        "count": cfg["pile"]["count"],
        "piles": args.piles,
        "seed": args.seed,
        "pre_grasps": len(GRID_SPREADS_DEG) * len(GRID_FINGERS_DEG),
        "threads": args.threads,
        "parallelism": "processes (multiprocessing.Pool), one trial at a time each" if args.threads > 1
        else "single process",
        "trials": n,
        "refused": len(jobs) - n,
        "refused_pre_grasps": [{"spread_deg": j[1], "finger_deg": j[2]}
                               for j, r in zip(jobs, results) if r is None and j[0] is piles[0]],
        "histogram": hist,
        "held_share": (n - hist[0]) / max(n, 1),
        "fell_out": sum(1 for r in ok if r["in_contact_before_lift"] > r["label"]),
        "closed_range": range_tally(r["closed_joints"] for r in ok),
        "trials_all_fingers_stalled": sum(1 for r in ok if r["fingers_stalled"] == 3),
        "hand_ball_penetration_closed_mm": {
            "median": 1e3 * float(np.median(pen)) if pen else None,
            "worst": 1e3 * max(pen) if pen else None,
        },
        "trials_per_second": n / run_wall,
        "sim_seconds_per_trial": sim_seconds / max(n, 1),
        "real_time_factor": sim_seconds / run_wall,
        "pile_drop_seconds": drop_seconds,
        "wall_seconds": time.perf_counter() - wall,
        "physics_share": physics / max(trial_wall, 1e-12),
        "phase_share": [p / max(physics, 1e-12) for p in phase_t],
        "phase_ms_per_step": [1e3 * p / max(c, 1) for p, c in zip(phase_t, phase_n)],
        "piles_settled": [
            {k: v for k, v in p.items() if k != "qpos"}
            for p in piles
        ],
        "mujoco_options": {
            "timestep": m.opt.timestep,
            "integrator": "implicitfast",
            "solver": ["PGS", "CG", "Newton"][m.opt.solver],
            "iterations": m.opt.iterations,
            "tolerance": m.opt.tolerance,
            "cone": ["pyramidal", "elliptic"][m.opt.cone],
            "contact_solref": m.geom_solref[0].tolist(),
            "contact_solimp": m.geom_solimp[0].tolist(),
            "limit_solref": m.jnt_solref[-1].tolist(),
        },
    }
    if args.trials_out:
        with open(args.trials_out, "w") as f:
            json.dump(ok, f)
    if args.json:
        print(json.dumps(report, indent=2))
        return
    pct = [100 * h / max(n, 1) for h in hist]
    cr = report["closed_range"]
    print(f"mujoco peer ({report['simulator']}, {args.solver}): {n} trials ({args.piles} piles of {report['count']} balls x "
          f"{report['pre_grasps']} pre-grasps; {report['refused']} refused: hand does not fit the bin)")
    print("  held after lift   0      1      2      3      4+")
    print("  trials         " + "".join(f"{h:>6} " for h in hist))
    print("  share          " + "".join(f"{p:>5.1f}% " for p in pct))
    print(f"  held one or more: {100 * report['held_share']:.1f}%")
    print(f"  closed frames: {cr['frames']} frames, every joint within 1 deg of its range in "
          f"{100 * cr['within_1deg']:.2f} %, {cr['beyond_3deg']} more than 3 deg out, "
          f"worst {cr['worst_deg']:.2f} deg")
    hp = report["hand_ball_penetration_closed_mm"]
    if hp["worst"] is not None:
        print(f"  hand-ball penetration at the closed frame: median {hp['median']:.2f} mm, "
              f"worst {hp['worst']:.2f} mm")
    for p in report["piles_settled"]:
        print(f"  pile {p['seed']}: {'settled' if p['settled'] else 'NOT settled'} after "
              f"{p['settle_seconds']:.2f} s simulated (fastest ball {1e3 * p['max_speed']:.1f} mm/s, "
              f"in the bin {1e3 * p['max_speed_in_bin']:.1f} mm/s), {p['outside_bin']} outside the bin "
              f"({p['overlapping_at_drop']} pairs overlapping at the drop, deepest "
              f"{1e3 * p['deepest_overlap_at_drop']:.1f} mm), top at {p['top_z']:.3f} m")
    print(f"  time inside mj_step: {100 * report['physics_share']:.0f}% of the trials' wall time")
    print(f"  speed: {report['trials_per_second']:.2f} trials/s on {args.threads} "
          f"{'processes' if args.threads > 1 else 'process'}, "
          f"{report['sim_seconds_per_trial']:.2f} s simulated per trial, "
          f"{report['real_time_factor']:.1f}x real time; pile drop {drop_seconds:.2f} s")


if __name__ == "__main__":
    main()
