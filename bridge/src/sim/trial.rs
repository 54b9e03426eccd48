//! The paper's trial protocol: a pre-shaped hand goes down into a settled
//! pile, closes until every finger stalls, records the before-lift frame,
//! lifts, holds, and counts what it still holds.

use std::time::Instant;

use nalgebra::{Isometry3, Point3};
use serde::Serialize;

use handful_core::arm::{iso_to_pose, ArmModel};
use handful_core::fixed::BoundedVec;
use handful_core::fixed::Maybe;
use handful_core::hand::{Finger, HandModel, Pad};
use handful_core::msg::{
    ArmState, HandState, LabelSource, PreGrasp, SceneObject, SceneState, TrialEvent, TrialPhase,
    CELLS_PER_PAD, HAND_JOINTS,
};
use handful_core::sink::MessageSink;

use super::config::{BinSpec, SimConfig};
use super::hand::{preshape, LinkContact, Readout, SimHand};
use super::sensors::{SensorModel, SensorProfile};
use super::world::{ObjectPose, PileSnapshot, SimWorld, Tag};
use super::SimError;

/// Highest a grasp may stop above the pile top (negative depth), m.
pub const MAX_HOVER: f64 = 0.1;

/// Where and how the hand grasps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GraspPlan {
    /// Spread angle, rad.
    pub spread: f64,
    /// Inner-link pre-shape of F1, F2, F3, rad.
    pub fingers: [f64; 3],
    /// Hand axis position over the bin, world x and y, m.
    pub x: f64,
    pub y: f64,
    /// Hand rotation about the vertical, rad.
    pub yaw: f64,
    /// How far the hand's lowest point goes below the pile top, m
    /// (negative: stays above it, down to -MAX_HOVER); None for as deep as
    /// the floor clearance allows.
    pub depth: Option<f64>,
}

/// Who a trial is and when it starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrialStart {
    pub trial_id: u64,
    /// Seed of the sensor noise.
    pub seed: u64,
    /// Stamp of simulated time zero, ns since the Unix epoch.
    pub epoch_ns: u64,
}

impl TrialStart {
    pub fn new(trial_id: u64, seed: u64, epoch_ns: u64) -> Self {
        TrialStart {
            trial_id,
            seed,
            epoch_ns,
        }
    }
}

/// The published hand and arm state at one moment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Frame {
    pub hand: HandState,
    pub arm: ArmState,
}

/// How far the opened hand rises before a re-grasp descends again, m.
pub const REGRASP_RISE: f64 = 0.03;

/// How far above both rims the hand's lowest point (and an object under
/// it) passes when carrying to a second bin, m.
pub const CARRY_CLEARANCE: f64 = 0.03;

/// How long the opened hand waits for what it let go to come to rest, s
/// (a ping-pong ball dropped into a bin bounces for about this long).
pub const LET_GO_TIME: f64 = 1.0;

/// What one trial came to.
#[derive(Clone, Debug, Serialize)]
pub struct TrialOutcome {
    pub trial_id: u64,
    /// Objects still held after the lift and hold.
    pub label: u32,
    /// Re-grasps a policy asked for before the lift.
    pub regrasps: u32,
    /// Finger openings a policy asked for while lifting.
    pub releases: u32,
    /// The policy would not lift (no decision came): the hand opened and
    /// rose out empty, the trial has no label.
    pub aborted: bool,
    /// Objects touching the hand in the before-lift frame.
    pub in_contact_before_lift: u32,
    /// Where they press in that frame: each object on each link face.
    pub contacts_before_lift: Vec<LinkContact>,
    /// The objects held after the lift (pile indices, ascending).
    pub held_after_lift: Vec<u32>,
    pub before_lift: Frame,
    pub after_lift: Frame,
    /// The simulated joints' true angles (before any sensor profile) in
    /// those two frames, rad.
    pub joints_before_lift: [f64; HAND_JOINTS],
    pub joints_after_lift: [f64; HAND_JOINTS],
    /// The hand's vertical support of its contacts after the lift (mean
    /// over the second half of the hold), N, and the weight of the held
    /// objects.
    pub support_after_lift: f64,
    pub held_weight: f64,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    /// Of `wall_seconds`, the time inside rapier's physics step.
    pub physics_seconds: f64,
    /// Of that, per phase, and the steps each phase took.
    pub phases: [PhaseTime; 4],
    pub steps: u64,
    /// Objects simulated (not frozen) during the trial.
    pub live_objects: usize,
    pub pile_count: u32,
}

/// The parts of a trial the time is counted by.
pub const PHASE_NAMES: [&str; 4] = ["approach", "close", "lift", "hold"];

/// Time inside rapier's step during one phase of a trial
/// ([`PHASE_NAMES`]: the descents, re-grasps' rises included; the closes;
/// the lift; the hold).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PhaseTime {
    pub physics_seconds: f64,
    pub steps: u64,
}

/// What runs trials: the configuration and the two models.
#[derive(Clone, Debug)]
pub struct Simulator {
    pub config: SimConfig,
    pub hand: HandModel,
    pub arm: ArmModel,
}

/// One trial's mutable state.
pub(super) struct Run<'a> {
    sim: &'a Simulator,
    world: SimWorld,
    hand: SimHand,
    sensors: SensorModel,
    sink: &'a mut dyn MessageSink,
    trial_id: u64,
    epoch_ns: u64,
    step: u64,
    q: [f64; 6],
    readout: Readout,
    hand_seq: u64,
    arm_seq: u64,
    scene_seq: u64,
    last: Option<Frame>,
    areas: [[f64; CELLS_PER_PAD]; 4],
    pre_grasp: PreGrasp,
    /// Wall time inside rapier's step.
    physics_seconds: f64,
    /// The phase under way ([`PHASE_NAMES`]) and each phase's time.
    phase: usize,
    phases: [PhaseTime; 4],
}

impl Simulator {
    pub fn new(config: SimConfig) -> Self {
        Simulator {
            config,
            hand: HandModel::default(),
            arm: ArmModel::default(),
        }
    }

    /// What a controller driving this arm is set up with: the UR5e model
    /// and, as its payload, the hand: every link's mass, placed at the
    /// palm's centre (the fingers, a quarter of the mass, move about it).
    pub fn controller_model(&self) -> crate::ur::outputs::ControllerModel {
        let d = &self.config.drive;
        let palm = Point3::from(self.hand.palm_body().centre);
        let cog = self.arm.mount_iso() * palm;
        crate::ur::outputs::ControllerModel {
            arm: self.arm.clone(),
            payload: handful_core::arm::Payload {
                mass: d.palm_mass + 3.0 * (d.inner_mass + d.outer_mass),
                cog: [cog.x, cog.y, cog.z],
            },
        }
    }

    /// The hand frame for an axis position, yaw and height: palm facing
    /// down.
    pub fn hand_pose(&self, x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        handful_core::arm::hand_down(x, y, z, yaw)
    }

    /// The TCP pose the arm must reach for a hand pose.
    pub(crate) fn tcp_for_hand(&self, hand: &Isometry3<f64>) -> Isometry3<f64> {
        self.arm.tcp_for_hand(hand)
    }

    /// Checks a plan against the hand's ranges, the bin, the pile and the
    /// arm's reach; returns the heights of the hand frame at the start, the
    /// bottom and the top of the lift.
    pub fn check_plan(&self, plan: &GraspPlan, pile: &PileSnapshot) -> Result<[f64; 3], SimError> {
        self.config.validate()?;
        let lim = &self.hand.limits;
        if !lim.spread.contains(plan.spread) {
            return Err(SimError::OutOfRange(format!(
                "spread {:.1} deg is outside 0..180 deg",
                plan.spread.to_degrees()
            )));
        }
        for (i, f) in plan.fingers.iter().enumerate() {
            if !lim.inner.contains(*f) {
                return Err(SimError::OutOfRange(format!(
                    "finger F{} pre-shape {:.1} deg is outside 0..140 deg",
                    i + 1,
                    f.to_degrees()
                )));
            }
        }
        if !plan.yaw.is_finite() || !plan.x.is_finite() || !plan.y.is_finite() {
            return Err(SimError::OutOfRange("wrist pose is not finite".into()));
        }
        let bin = &self.config.bin;
        if (plan.x - bin.origin[0]).abs() > bin.inner[0] / 2.0
            || (plan.y - bin.origin[1]).abs() > bin.inner[1] / 2.0
        {
            return Err(SimError::OutOfRange(format!(
                "wrist ({:.3}, {:.3}) m is not over the bin (centre {:.3}, {:.3}, inner {:.2} x {:.2} m)",
                plan.x, plan.y, bin.origin[0], bin.origin[1], bin.inner[0], bin.inner[1]
            )));
        }
        let p = &self.config.protocol;
        let joints = preshape(&self.hand, plan.spread, plan.fingers);
        // How far the pre-shaped hand reaches below its own frame.
        let probe = SimHand::probe_clearance(
            &self.hand,
            &self.hand_pose(plan.x, plan.y, 0.0, plan.yaw),
            &joints,
        );
        let top = pile.top_z();
        let floor = bin.floor_z() + p.floor_clearance;
        let deepest = top - floor;
        // By default the lowest point goes as deep as it may: in an empty
        // bin, just above the floor.
        let depth = plan.depth.unwrap_or(deepest);
        // A negative depth keeps the hand above the pile.
        let shallowest = -MAX_HOVER;
        if !(shallowest..=deepest + 1e-9).contains(&depth) {
            return Err(SimError::OutOfRange(format!(
                "depth {depth:.3} m: the hand's lowest point may go {shallowest:.2}..{deepest:.3} m \
                 below the pile top (pile top {top:.3} m, floor clearance {:.3} m)",
                p.floor_clearance
            )));
        }
        let start_z = top + p.approach_clearance - probe;
        let bottom_z = top - depth - probe;
        let bottom = self.hand_pose(plan.x, plan.y, bottom_z, plan.yaw);
        if SimHand::clearance_of(&self.hand, &bottom, &joints, bin).1 {
            return Err(SimError::OutOfRange(format!(
                "the pre-shaped hand (spread {:.0} deg, fingers {:.0}/{:.0}/{:.0} deg) at ({:.3}, {:.3}) m \
                 reaches outside the bin's walls below the rim",
                plan.spread.to_degrees(),
                plan.fingers[0].to_degrees(),
                plan.fingers[1].to_degrees(),
                plan.fingers[2].to_degrees(),
                plan.x,
                plan.y
            )));
        }
        let lift_z = bottom_z + p.lift_height;
        let mut seed = self.config.arm_home;
        for (what, z) in [("start", start_z), ("grasp", bottom_z), ("lift", lift_z)] {
            let tcp = self.tcp_for_hand(&self.hand_pose(plan.x, plan.y, z, plan.yaw));
            seed = self.arm.inverse_nearest(&tcp, &seed).map_err(|e| {
                SimError::Unreachable(format!(
                    "the {what} pose of the wrist at ({:.3}, {:.3}, {:.3}) m: {e}",
                    plan.x, plan.y, z
                ))
            })?;
        }
        Ok([start_z, bottom_z, lift_z])
    }

    /// The lowest hand frame height a grasp of `plan` may go to (its
    /// lowest point at the floor clearance).
    fn deepest_bottom(&self, plan: &GraspPlan) -> f64 {
        let joints = preshape(&self.hand, plan.spread, plan.fingers);
        let probe = SimHand::probe_clearance(
            &self.hand,
            &self.hand_pose(plan.x, plan.y, 0.0, plan.yaw),
            &joints,
        );
        self.config.bin.floor_z() + self.config.protocol.floor_clearance - probe
    }

    /// The hand frame's height for carrying over the rims of the first
    /// bin and `to`: the hand's lowest point (at `joints`) one object and
    /// [`CARRY_CLEARANCE`] above the higher rim.
    fn carry_z(&self, plan: &GraspPlan, joints: &[f64; HAND_JOINTS], to: &BinSpec) -> f64 {
        let rim = self.config.bin.rim_z().max(to.rim_z());
        rim + CARRY_CLEARANCE + self.config.pile.object.size - probe_below(self, joints, plan)
    }

    /// Checks that `to` stands on the table beside the first bin (their
    /// walls apart) and that the arm reaches over its centre at the
    /// carrying height.
    pub fn check_transfer(
        &self,
        plan: &GraspPlan,
        pile: &PileSnapshot,
        to: &BinSpec,
    ) -> Result<(), SimError> {
        let bin = &self.config.bin;
        if to
            .inner
            .iter()
            .any(|v| !(v.is_finite() && *v > 2.0 * pile.pile.object.size))
        {
            return Err(SimError::BadConfig(format!(
                "second bin {:?} m: each inner side must exceed two objects ({} m)",
                to.inner, pile.pile.object.size
            )));
        }
        if (to.origin[2] - bin.origin[2]).abs() > 1e-9 {
            return Err(SimError::BadConfig(format!(
                "second bin at z = {} m: it stands on the table with the first (z = {} m)",
                to.origin[2], bin.origin[2]
            )));
        }
        let apart = |k: usize| {
            (to.origin[k] - bin.origin[k]).abs()
                >= (to.inner[k] + bin.inner[k]) / 2.0 + to.wall_thickness + bin.wall_thickness
        };
        if !(apart(0) || apart(1)) {
            return Err(SimError::BadConfig(format!(
                "second bin at ({:.3}, {:.3}) m overlaps the first (centre {:.3}, {:.3})",
                to.origin[0], to.origin[1], bin.origin[0], bin.origin[1]
            )));
        }
        let joints = preshape(&self.hand, plan.spread, plan.fingers);
        let z = self.carry_z(plan, &joints, to);
        let over = self.hand_pose(to.origin[0], to.origin[1], z, plan.yaw);
        self.arm
            .inverse_nearest(&self.tcp_for_hand(&over), &self.config.arm_home)
            .map_err(|e| {
                SimError::Unreachable(format!(
                    "the wrist over the second bin at ({:.3}, {:.3}, {z:.3}) m: {e}",
                    to.origin[0], to.origin[1]
                ))
            })?;
        Ok(())
    }

    /// Runs one trial on a settled pile.
    pub fn run_trial(
        &self,
        pile: &PileSnapshot,
        plan: &GraspPlan,
        profile: &SensorProfile,
        start: TrialStart,
        sink: &mut dyn MessageSink,
    ) -> Result<TrialOutcome, SimError> {
        self.run_trial_with(pile, plan, profile, start, sink, None)
    }

    /// [`Simulator::run_trial`] with a grasp policy: at each `closed`
    /// phase `policy(trial_id, attempt)` says lift (None) or re-grasp with
    /// the grasp depth changed by `dz` m (Some; positive = deeper): the
    /// hand opens to its pre-shape while rising [`REGRASP_RISE`], descends
    /// again (a new `approach` event) to the new depth (kept within the
    /// pile and above the floor clearance) and closes again (a new
    /// `closed` event).
    pub fn run_trial_with(
        &self,
        pile: &PileSnapshot,
        plan: &GraspPlan,
        profile: &SensorProfile,
        start: TrialStart,
        sink: &mut dyn MessageSink,
        policy: Option<&mut dyn FnMut(u64, u32) -> Option<f64>>,
    ) -> Result<TrialOutcome, SimError> {
        let mut regrasps = Regrasps(policy);
        let round = self.run_round(
            pile,
            plan,
            profile,
            start,
            sink,
            &mut regrasps,
            &RoundSpec::default(),
        )?;
        Ok(round.trial)
    }

    /// One trial as a pick protocol runs it: [`Simulator::run_trial_with`]
    /// with a [`TrialPolicy`] that may also open fingers while the hand
    /// rises, and, as `spec` asks, the held objects carried to a second bin
    /// (or let go over the first) and the pile left behind settled again.
    #[allow(clippy::too_many_arguments)]
    pub fn run_round(
        &self,
        pile: &PileSnapshot,
        plan: &GraspPlan,
        profile: &SensorProfile,
        start: TrialStart,
        sink: &mut dyn MessageSink,
        policy: &mut dyn TrialPolicy,
        spec: &RoundSpec,
    ) -> Result<RoundOutcome, SimError> {
        let TrialStart {
            trial_id,
            seed,
            epoch_ns,
        } = start;
        let wall = Instant::now();
        let [start_z, bottom_z, lift_z] = self.check_plan(plan, pile)?;
        if let Some(to) = &spec.transfer_to {
            self.check_transfer(plan, pile, to)?;
        }
        let cfg = &self.config;
        let mut world = SimWorld::restore(pile, cfg.physics);
        if let Some(to) = &spec.transfer_to {
            world.add_bin(to);
        }
        let live = world.freeze_outside(plan.x, plan.y, cfg.physics.freeze_radius);
        let joints = preshape(&self.hand, plan.spread, plan.fingers);
        let start = self.hand_pose(plan.x, plan.y, start_z, plan.yaw);
        let hand = SimHand::new(&mut world, self.hand.clone(), cfg.drive, start, joints);
        let q = self
            .arm
            .inverse_nearest(&self.tcp_for_hand(&start), &cfg.arm_home)
            .map_err(|e| SimError::Unreachable(e.to_string()))?;
        let areas = pad_areas(&self.hand);
        let wrist = self.tcp_for_hand(&self.hand_pose(plan.x, plan.y, bottom_z, plan.yaw));
        let pre_grasp = PreGrasp {
            spread: plan.spread,
            fingers: plan.fingers,
            wrist_pose: iso_to_pose(&wrist),
        };
        let mut run = Run {
            sim: self,
            world,
            hand,
            sensors: SensorModel::new(profile.clone(), seed),
            sink,
            trial_id,
            epoch_ns,
            step: 0,
            q,
            readout: Readout::default(),
            hand_seq: 0,
            arm_seq: 0,
            scene_seq: 0,
            last: None,
            areas,
            pre_grasp,
            physics_seconds: 0.0,
            phase: 0,
            phases: [PhaseTime::default(); 4],
        };
        run.event(TrialPhase::Start, None);
        run.publish();

        // Approach straight down into the pile, close until every finger
        // stalls, and report the closed grasp.
        let dt = cfg.physics.dt;
        let mut z = start_z;
        let (mut before, mut in_contact, mut contacts) = run.grasp(plan, &mut z, bottom_z)?;

        // Re-grasps, while the policy asks for them: the hand opens to its
        // pre-shape while rising, and grasps again at another depth, or,
        // moved to another place, rises clear of the pile first (a place
        // where the pre-shaped hand would not fit is not gone to).
        let mut regrasps = 0u32;
        let floor_z = bottom_z.min(self.deepest_bottom(plan));
        let mut at_z = bottom_z;
        let mut now = *plan;
        while let Some(g) = policy.at_closed(trial_id, regrasps) {
            regrasps += 1;
            run.hand.open_to(&joints);
            run.phase = 0;
            let to = (g.shift != [0.0; 2])
                .then(|| GraspPlan {
                    x: now.x + g.shift[0],
                    y: now.y + g.shift[1],
                    ..now
                })
                .filter(|p| self.check_plan(p, pile).is_ok());
            // Rise while the fingers open at their motors' speed; the
            // descent starts once both are done.
            let rise_to = if to.is_some() {
                start_z
            } else {
                at_z + REGRASP_RISE
            };
            while z < rise_to || !run.hand.opened() {
                z = (z + cfg.protocol.lift_speed * dt).min(rise_to);
                let pose = self.hand_pose(now.x, now.y, z, now.yaw);
                run.step_to(pose)?;
            }
            if let Some(to) = to {
                run.glide(&now, [to.x, to.y], z)?;
                run.world.thaw_within(to.x, to.y, cfg.physics.freeze_radius);
                now = to;
            }
            at_z = (bottom_z - g.deeper).clamp(floor_z, start_z - REGRASP_RISE);
            (before, in_contact, contacts) = run.grasp(&now, &mut z, at_z)?;
        }
        let plan = &now;
        if !policy.may_lift(trial_id) {
            let mut out = run.abort(
                pile, plan, z, start_z, &joints, spec, before, in_contact, contacts, regrasps, wall,
            )?;
            out.trial.live_objects = live;
            return Ok(out);
        }
        let lift_z = lift_z + (at_z - bottom_z);
        let joints_before_lift = run.hand.joints;

        // Lift and hold. Once the hand's lowest point is clear of the pile
        // by one object, what stays in the pile can no longer support what
        // the hand holds: the pile is frozen and only what the hand carries
        // (or drops) moves on. (Labels over the default sweep are the same
        // with and without.) The policy may open a finger in steps while
        // the hand rises and in the first half of the hold, one opening at
        // a time.
        run.event(TrialPhase::Lift, None);
        run.phase = 2;
        let object = pile.pile.object;
        let clear_z = pile.top_z() + object.size - probe_below(self, &run.hand.joints, plan);
        let mut pile_frozen = !cfg.physics.freeze_cleared_pile;
        let mut releases = 0u32;
        let mut releasing = false;
        let mut may_release = |run: &mut Run, z: f64| {
            if releasing {
                if !run.hand.opened() {
                    return;
                }
                run.hand.hold();
                releasing = false;
            }
            if let Some((finger, angle)) = policy.while_lifting(trial_id, z - at_z) {
                run.hand.release(finger, angle);
                releasing = true;
                releases += 1;
            }
        };
        while z < lift_z {
            z = (z + cfg.protocol.lift_speed * dt).min(lift_z);
            let pose = self.hand_pose(plan.x, plan.y, z, plan.yaw);
            run.step_to(pose)?;
            may_release(&mut run, z);
            if !pile_frozen && z >= clear_z {
                run.world.freeze_below(pile.top_z() - object.half_height());
                pile_frozen = true;
            }
        }
        let hold_steps = (cfg.protocol.hold_time / dt).ceil() as u64;
        run.phase = 3;
        let top = run.hand.pose;
        // The support is averaged over the second half of the hold: a
        // pinched object chatters from step to step, its mean is its weight.
        let mut support = 0.0;
        let mut support_steps = 0;
        for i in 0..hold_steps {
            run.step_to(top)?;
            if i >= hold_steps / 2 {
                support += run.readout.support;
                support_steps += 1;
            } else {
                may_release(&mut run, z);
            }
        }
        // An opening under way when releases stop is finished as asked.
        run.hand.hold();
        let support = support / support_steps.max(1) as f64;
        let held = run.held();
        let label = held.len() as u32;
        let after = run.publish();
        let joints_after_lift = run.hand.joints;
        run.event(TrialPhase::Settled, None);
        let held_after_lift: Vec<u32> = held.iter().map(|&i| i as u32).collect();

        // Where what the hand holds goes: into the second bin, or back
        // into the first.
        let mut delivery = None;
        if spec.transfer_to.is_some() || spec.keep_pile {
            let to = spec
                .transfer_to
                .filter(|_| policy.transfer(trial_id, &held_after_lift));
            delivery = Some(run.deliver(plan, z, to.as_ref())?);
        }
        run.event(TrialPhase::End, Some(label));
        run.scene();
        let left = match (&delivery, spec.keep_pile) {
            (Some(d), true) => Some(run.pile_left(pile, d)),
            _ => None,
        };
        let held_weight = label as f64 * pile.pile.object.weight();
        let trial = TrialOutcome {
            trial_id,
            label,
            regrasps,
            releases,
            aborted: false,
            in_contact_before_lift: in_contact,
            contacts_before_lift: contacts,
            held_after_lift,
            before_lift: before,
            after_lift: after,
            joints_before_lift,
            joints_after_lift,
            support_after_lift: support,
            held_weight,
            sim_seconds: run.step as f64 * dt,
            wall_seconds: wall.elapsed().as_secs_f64(),
            physics_seconds: run.physics_seconds,
            phases: run.phases,
            steps: run.step,
            live_objects: live,
            pile_count: pile.objects.len() as u32,
        };
        Ok(RoundOutcome {
            trial,
            delivery,
            left,
        })
    }
}

/// What a pick protocol's policy decides inside one trial (the default
/// of each: as the paper's protocol does).
pub trait TrialPolicy {
    /// At the `closed` phase of grasp `attempt` (0: the first): grasp
    /// again (Some), or lift (None).
    fn at_closed(&mut self, _trial_id: u64, _attempt: u32) -> Option<Regrasp> {
        None
    }
    /// Once no re-grasp is asked for: whether to lift (true) or to abort
    /// the round, the hand opening and rising out of the pile without a
    /// lift (a policy whose decision did not come must not lift blind).
    fn may_lift(&mut self, _trial_id: u64) -> bool {
        true
    }
    /// At each step of the lift and of the first half of the hold, the
    /// hand `rise` m above its grasp, once any earlier opening is done: a
    /// finger to open by an angle, rad (both its links, at the motor's
    /// opening speed; the others held), or None.
    fn while_lifting(&mut self, _trial_id: u64, _rise: f64) -> Option<(Finger, f64)> {
        None
    }
    /// After the hold, when the round may carry to a second bin: whether
    /// to (true) or to let go over the first bin (false). `held` is what
    /// the simulation counts; a policy that stands for a real hand must
    /// not read it (it is there for tests and oracles).
    fn transfer(&mut self, _trial_id: u64, _held: &[u32]) -> bool {
        true
    }
}

/// The re-grasp closure of [`Simulator::run_trial_with`] as a policy.
struct Regrasps<'a>(Option<&'a mut dyn FnMut(u64, u32) -> Option<f64>>);

impl TrialPolicy for Regrasps<'_> {
    fn at_closed(&mut self, trial_id: u64, attempt: u32) -> Option<Regrasp> {
        let deeper = self.0.as_mut().and_then(|p| p(trial_id, attempt))?;
        Some(Regrasp {
            deeper,
            shift: [0.0; 2],
        })
    }
}

/// A grasp again, as a policy asks for it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Regrasp {
    /// Depth change from the planned grasp, m (positive: deeper).
    pub deeper: f64,
    /// Where to go, world x and y from the present place, m (zero: the
    /// same place).
    pub shift: [f64; 2],
}

/// What a round of a pick protocol does after the paper's trial.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoundSpec {
    /// The second bin the held objects are carried to (it stands in the
    /// world for the whole trial).
    pub transfer_to: Option<BinSpec>,
    /// Settle the first bin's pile again once the hand is out of it, for
    /// the next round ([`RoundOutcome::left`]).
    pub keep_pile: bool,
}

/// Where the objects went after the hold.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Delivery {
    /// Whether the hand carried to the second bin (false: it opened over
    /// the first).
    pub carried: bool,
    /// Objects resting in the second bin once the hand opened there.
    pub transferred: Vec<u32>,
    /// Objects outside both bins (dropped on the table on the way).
    pub lost: Vec<u32>,
}

/// One trial of a pick protocol.
#[derive(Clone, Debug)]
pub struct RoundOutcome {
    pub trial: TrialOutcome,
    pub delivery: Option<Delivery>,
    /// The first bin's objects, settled again without the hand
    /// (`keep_pile`).
    pub left: Option<PileSnapshot>,
}

/// How far the hand (at `joints`) reaches below its frame.
fn probe_below(sim: &Simulator, joints: &[f64; HAND_JOINTS], plan: &GraspPlan) -> f64 {
    SimHand::probe_clearance(
        &sim.hand,
        &sim.hand_pose(plan.x, plan.y, 0.0, plan.yaw),
        joints,
    )
}

impl Run<'_> {
    fn stamp(&self) -> u64 {
        self.stamp_at(self.step as f64)
    }

    /// The stamp of a (fractional) step.
    fn stamp_at(&self, step: f64) -> u64 {
        self.epoch_ns + (step * self.sim.config.physics.dt * 1e9).round() as u64
    }

    fn event(&mut self, phase: TrialPhase, label: Option<u32>) {
        let e = TrialEvent {
            stamp_ns: self.stamp(),
            trial_id: self.trial_id,
            phase,
            pre_grasp: self.pre_grasp,
            object_kind: self.world.pile.object.kind,
            pile_count: self.world.objects.len() as u32,
            label: Maybe::from(label),
            source: LabelSource::Sim,
        };
        self.sink.trial_event(&e);
    }

    /// An approach event, the hand straight down from `z` to `bottom_z`,
    /// closing until every finger stalls (or the close time is up), the
    /// grasp held: its frame, how many objects touch and where, after a
    /// closed event.
    fn grasp(
        &mut self,
        plan: &GraspPlan,
        z: &mut f64,
        bottom_z: f64,
    ) -> Result<(Frame, u32, Vec<LinkContact>), SimError> {
        let sim = self.sim;
        let dt = sim.config.physics.dt;
        // Opened for a re-grasp, the fingers now hold their pre-shape.
        self.hand.hold();
        self.event(TrialPhase::Approach, None);
        self.phase = 0;
        while *z > bottom_z {
            *z = (*z - sim.config.protocol.descend_speed * dt).max(bottom_z);
            self.step_to(sim.hand_pose(plan.x, plan.y, *z, plan.yaw))?;
        }
        self.hand.close();
        self.phase = 1;
        let bottom = self.hand.pose;
        let max_steps = (sim.config.drive.max_close_time / dt).ceil() as u64;
        for _ in 0..max_steps {
            if self.hand.all_stalled() {
                break;
            }
            self.step_to(bottom)?;
        }
        self.hand.hold();
        let frame = self.publish();
        let in_contact = self.readout.touching.len() as u32;
        let contacts = self.hand.contacts(&self.world);
        self.event(TrialPhase::Closed, None);
        Ok((frame, in_contact, contacts))
    }

    /// One physics step with the palm moving to `pose`.
    fn step_to(&mut self, pose: Isometry3<f64>) -> Result<(), SimError> {
        let from = self.hand.pose;
        self.hand.drive_step(&mut self.world);
        self.hand.move_palm(&mut self.world, pose);
        let t = Instant::now();
        self.world.world.step();
        let took = t.elapsed().as_secs_f64();
        self.physics_seconds += took;
        self.phases[self.phase].physics_seconds += took;
        self.phases[self.phase].steps += 1;
        self.step += 1;
        self.hand.read_joints(&self.world);
        let tcp = self.sim.tcp_for_hand(&pose);
        self.readout = self.hand.read(&self.world, &tcp);
        // The arm is position-controlled along a known path: its state
        // comes at a finer rate than the physics, each from the IK of the
        // wrist pose at that instant.
        let physics = self.sim.config.physics;
        let n = physics.arm_per_step.max(1);
        let dt = physics.dt / n as f64;
        for k in 1..=n {
            let f = k as f64 / n as f64;
            let at = from.lerp_slerp(&pose, f);
            let tcp = self.sim.tcp_for_hand(&at);
            let q = self
                .sim
                .arm
                .inverse_nearest(&tcp, &self.q)
                .map_err(|e| SimError::Unreachable(format!("wrist path: {e}")))?;
            let qd = std::array::from_fn(|i| (q[i] - self.q[i]) / dt);
            self.q = q;
            let stamp = self.stamp_at(self.step as f64 - 1.0 + f);
            self.publish_arm(qd, stamp);
        }
        if self.step.is_multiple_of(physics.hand_every as u64) {
            self.publish_hand();
        }
        if self.step.is_multiple_of(physics.scene_every as u64) {
            self.scene();
        }
        Ok(())
    }

    fn publish_arm(&mut self, qd: [f64; 6], stamp_ns: u64) -> ArmState {
        let fk = self.sim.arm.forward(&self.q);
        let mut wrench = self.readout.wrench;
        self.sensors.apply_wrench(&mut wrench);
        let arm = ArmState {
            stamp_ns,
            seq: self.arm_seq,
            q: self.q,
            qd,
            tcp_pose: iso_to_pose(&fk.tcp),
            wrench,
        };
        self.arm_seq += 1;
        self.sink.arm_state(&arm);
        self.last = Some(Frame {
            hand: self.last.map(|f| f.hand).unwrap_or_default(),
            arm,
        });
        arm
    }

    fn publish_hand(&mut self) -> HandState {
        let mut h = HandState {
            stamp_ns: self.stamp(),
            seq: self.hand_seq,
            joints: self.hand.joints,
            strain: self.readout.strain,
            tactile: self.readout.tactile,
        };
        self.sensors.apply_hand(&mut h, &self.areas);
        self.hand_seq += 1;
        self.sink.hand_state(&h);
        if let Some(f) = self.last.as_mut() {
            f.hand = h;
        }
        h
    }

    /// The hand state now (published if it was not yet) with the latest arm
    /// state: a frame of the trial (before or after the lift).
    fn publish(&mut self) -> Frame {
        // A hand state already published at this instant is the frame: no
        // second reading with the same stamp.
        let hand = match self.last {
            Some(f) if self.hand_seq > 0 && f.hand.stamp_ns == self.stamp() => f.hand,
            _ => self.publish_hand(),
        };
        let f = Frame {
            hand,
            arm: self.last.map(|f| f.arm).unwrap_or_default(),
        };
        self.last = Some(f);
        f
    }

    /// Moves the hand at height `z` from over `from` to over `to` (x, y)
    /// at the lift speed on average, starting and stopping smoothly (what
    /// the hand holds is not jerked off).
    fn glide(&mut self, from: &GraspPlan, to: [f64; 2], z: f64) -> Result<(), SimError> {
        let sim = self.sim;
        let dt = sim.config.physics.dt;
        let d = ((to[0] - from.x).powi(2) + (to[1] - from.y).powi(2)).sqrt();
        let steps = (d / (sim.config.protocol.lift_speed * dt)).ceil().max(1.0) as u64;
        for k in 1..=steps {
            let t = k as f64 / steps as f64;
            let f = t * t * (3.0 - 2.0 * t);
            let x = from.x + (to[0] - from.x) * f;
            let y = from.y + (to[1] - from.y) * f;
            self.step_to(sim.hand_pose(x, y, z, from.yaw))?;
        }
        Ok(())
    }

    /// After the hold: carries to `to` (up until the hand clears both
    /// rims, then across on a smooth path), or stays over the first bin
    /// (None); opens the hand fully and lets what falls come to rest; says
    /// where the objects are.
    fn deliver(
        &mut self,
        plan: &GraspPlan,
        mut z: f64,
        to: Option<&BinSpec>,
    ) -> Result<Delivery, SimError> {
        let sim = self.sim;
        let cfg = &sim.config;
        let dt = cfg.physics.dt;
        let speed = cfg.protocol.lift_speed;
        self.phase = 2;
        let (mut x, mut y) = (plan.x, plan.y);
        if let Some(b) = to {
            let carry_z = sim.carry_z(plan, &self.hand.joints, b).max(z);
            while z < carry_z {
                z = (z + speed * dt).min(carry_z);
                self.step_to(sim.hand_pose(x, y, z, plan.yaw))?;
            }
            let to = [b.origin[0], b.origin[1]];
            self.glide(&GraspPlan { x, y, ..*plan }, to, z)?;
            [x, y] = to;
        }
        self.phase = 3;
        let open = preshape(&sim.hand, plan.spread, [0.0; 3]);
        self.hand.open_to(&open);
        let pose = sim.hand_pose(x, y, z, plan.yaw);
        for _ in 0..(LET_GO_TIME / dt).ceil() as u64 {
            self.step_to(pose)?;
        }
        self.hand.hold();
        Ok(self.whereabouts(to))
    }

    /// Where the objects are: in the second bin `to` (if any), in the
    /// first, or outside both.
    fn whereabouts(&self, to: Option<&BinSpec>) -> Delivery {
        let mut delivery = Delivery {
            carried: to.is_some(),
            ..Delivery::default()
        };
        let size = self.world.pile.object.size;
        for i in 0..self.world.objects.len() {
            let p = self.world.object_pose(i).translation.vector;
            if to.is_some_and(|b| b.holds(p.into(), size)) {
                delivery.transferred.push(i as u32);
            } else if !self.sim.config.bin.holds(p.into(), size) {
                delivery.lost.push(i as u32);
            }
        }
        delivery
    }

    /// A round its policy will not lift: the hand opens to its pre-shape
    /// where it closed and rises out of the pile empty; the trial ends
    /// without a label (nothing was lifted to count).
    #[allow(clippy::too_many_arguments)]
    fn abort(
        mut self,
        pile: &PileSnapshot,
        plan: &GraspPlan,
        mut z: f64,
        start_z: f64,
        joints: &[f64; HAND_JOINTS],
        spec: &RoundSpec,
        before: Frame,
        in_contact: u32,
        contacts: Vec<LinkContact>,
        regrasps: u32,
        wall: Instant,
    ) -> Result<RoundOutcome, SimError> {
        let sim = self.sim;
        let dt = sim.config.physics.dt;
        let joints_before_lift = self.hand.joints;
        self.hand.open_to(joints);
        self.phase = 0;
        while z < start_z || !self.hand.opened() {
            z = (z + sim.config.protocol.lift_speed * dt).min(start_z);
            self.step_to(sim.hand_pose(plan.x, plan.y, z, plan.yaw))?;
        }
        self.hand.hold();
        // What the rising hand may have dragged out comes to rest.
        let top = self.hand.pose;
        for _ in 0..(LET_GO_TIME / dt).ceil() as u64 {
            self.step_to(top)?;
        }
        let after = self.publish();
        self.event(TrialPhase::End, None);
        self.scene();
        let delivery = (spec.transfer_to.is_some() || spec.keep_pile).then(|| Delivery {
            carried: false,
            ..self.whereabouts(None)
        });
        let left = match (&delivery, spec.keep_pile) {
            (Some(d), true) => Some(self.pile_left(pile, d)),
            _ => None,
        };
        let trial = TrialOutcome {
            trial_id: self.trial_id,
            label: 0,
            regrasps,
            releases: 0,
            aborted: true,
            in_contact_before_lift: in_contact,
            contacts_before_lift: contacts,
            held_after_lift: Vec::new(),
            before_lift: before,
            after_lift: after,
            joints_before_lift,
            joints_after_lift: self.hand.joints,
            support_after_lift: 0.0,
            held_weight: 0.0,
            sim_seconds: self.step as f64 * dt,
            wall_seconds: wall.elapsed().as_secs_f64(),
            physics_seconds: self.physics_seconds,
            phases: self.phases,
            steps: self.step,
            // Set by the caller, which froze the pile.
            live_objects: 0,
            pile_count: pile.objects.len() as u32,
        };
        Ok(RoundOutcome {
            trial,
            delivery,
            left,
        })
    }

    /// The first bin's objects (neither carried off nor lost), settled
    /// again without the hand: the pile the next round grasps in.
    fn pile_left(&self, pile: &PileSnapshot, delivery: &Delivery) -> PileSnapshot {
        let gone = |i: u32| delivery.transferred.contains(&i) || delivery.lost.contains(&i);
        let now = self.world.snapshot(pile.seed, pile.settle_seconds);
        let objects: Vec<ObjectPose> = now
            .objects
            .into_iter()
            .enumerate()
            .filter(|(i, _)| !gone(*i as u32))
            .map(|(_, o)| o)
            .collect();
        let mut spec = pile.pile;
        spec.count = objects.len();
        let kept = PileSnapshot {
            pile: spec,
            objects,
            ..pile.clone()
        };
        let mut w = SimWorld::restore(&kept, self.sim.config.physics);
        let t = w.settle();
        w.snapshot(pile.seed, pile.settle_seconds + t)
    }

    /// Objects supported by the hand now.
    fn held(&self) -> Vec<usize> {
        held_objects(&self.world, &self.readout.touching)
    }

    fn scene(&mut self) {
        let held = self.held();
        let s = scene_of(
            &self.world,
            &held,
            self.stamp(),
            self.scene_seq,
            self.trial_id,
        );
        self.scene_seq += 1;
        self.sink.scene_state(&s);
    }
}

/// Each pad's cell areas, cm^2 (the sensors turn forces into pressures
/// with them).
pub(super) fn pad_areas(hand: &HandModel) -> [[f64; CELLS_PER_PAD]; 4] {
    let mut areas = [[0.0; CELLS_PER_PAD]; 4];
    for pad in Pad::ALL {
        for (i, c) in hand.tactile.pad(pad).iter().enumerate() {
            areas[pad.index()][i] = c.area_cm2();
        }
    }
    areas
}

/// Objects supported by the hand: touching it (`touching`, as the readout
/// found them), or pressed on by an object that is, and so on.
pub(super) fn held_objects(world: &SimWorld, touching: &[usize]) -> Vec<usize> {
    let colliders = &world.world.colliders;
    let n = world.objects.len();
    let mut held = vec![false; n];
    let mut queue: Vec<usize> = touching.to_vec();
    for &i in &queue {
        held[i] = true;
    }
    while let Some(i) = queue.pop() {
        let ch = world.objects[i].collider;
        for pair in world.world.narrow_phase.contact_pairs_with(ch) {
            let other = if pair.collider1 == ch {
                pair.collider2
            } else {
                pair.collider1
            };
            let Tag::Object(j) = Tag::decode(colliders[other].user_data) else {
                continue;
            };
            if held[j] {
                continue;
            }
            let pressing = pair
                .manifolds()
                .iter()
                .any(|m| m.points.iter().any(|p| p.data.impulse > 0.0));
            if pressing {
                held[j] = true;
                queue.push(j);
            }
        }
    }
    (0..n).filter(|&i| held[i]).collect()
}

/// The scene: the bin and every object, `held` marked.
pub(super) fn scene_of(
    world: &SimWorld,
    held: &[usize],
    stamp_ns: u64,
    seq: u64,
    trial_id: u64,
) -> SceneState {
    let o = world.pile.object;
    let mut objects = BoundedVec::new();
    for i in 0..world.objects.len() {
        let iso = world.object_pose(i);
        let q = iso.rotation.quaternion();
        let _ = objects.push(SceneObject {
            id: i as u32,
            kind: o.kind,
            held: held.contains(&i),
            size: o.size,
            position: iso.translation.vector.into(),
            orientation: [q.i, q.j, q.k, q.w],
        });
    }
    let bin = world.bin;
    SceneState {
        stamp_ns,
        seq,
        trial_id,
        bin_size: bin.inner,
        bin_origin: bin.origin,
        objects,
    }
}
