//! A trial log's 3D scene in Foxglove's own schemas, beside our channels,
//! so that Foxglove's 3D panel (and any reader of those schemas) draws the
//! arm, the hand, the pile, the tactile cells and the grasp volume:
//!
//! - `handful/<robot>/foxglove/transforms` (`foxglove.FrameTransforms`):
//!   with every ArmState the world, the UR5e's DH frames (`ur5e/link1` to
//!   `ur5e/link5`, `ur5e/flange`) and the palm (`hand/palm`, the hand
//!   frame on the flange); with every HandState the finger links
//!   (`hand/fN/inner`, `hand/fN/outer`).
//! - `handful/<robot>/foxglove/scene` (`foxglove.SceneUpdate`): with every
//!   SceneState the bin (floor and walls) and the objects (spheres or
//!   cubes, those held by the hand alone in the held colour); with a
//!   HandState at most every [`HAND_SCENE_PERIOD_NS`] the 96 tactile cells
//!   as cubes coloured by pressure (in their links' frames) and the
//!   grasp-volume hull as a triangle list (in the palm's frame).
//!
//! JSON, with Foxglove's exact schema names; the schemas written are
//! Foxglove's published JSON Schemas for those types (`schemas/`, from
//! `@foxglove/schemas` 2.1.0). Our own readers skip these channels.

use handful_core::arm::ArmModel;
use handful_core::colour;
use handful_core::hand::{Finger, HandModel, Hull, Pad};
use handful_core::msg::{ArmState, HandState, SceneState};
use handful_core::topic::RobotName;
use nalgebra::Isometry3;
use serde::Serialize;

pub const TRANSFORMS_SCHEMA: &str = "foxglove.FrameTransforms";
pub const SCENE_SCHEMA: &str = "foxglove.SceneUpdate";
/// Foxglove's JSON Schemas for the two types, as published.
pub const TRANSFORMS_JSON_SCHEMA: &str = include_str!("../schemas/foxglove.FrameTransforms.json");
pub const SCENE_JSON_SCHEMA: &str = include_str!("../schemas/foxglove.SceneUpdate.json");
/// The channels' last path parts, after `handful/<robot>/`.
pub const TRANSFORMS_PATH: &str = "foxglove/transforms";
pub const SCENE_PATH: &str = "foxglove/scene";

/// The robot of a Foxglove channel this writer makes, and whether it is
/// the scene (else the transforms), from its topic and schema name.
pub fn parse_channel(topic: &str, schema: &str) -> Option<(RobotName, bool)> {
    let rest = topic
        .strip_prefix(handful_core::topic::PREFIX)?
        .strip_prefix('/')?;
    let (robot, path) = rest.split_once('/')?;
    let scene = match (path, schema) {
        (SCENE_PATH, SCENE_SCHEMA) => true,
        (TRANSFORMS_PATH, TRANSFORMS_SCHEMA) => false,
        _ => return None,
    };
    Some((robot.parse().ok()?, scene))
}
/// The hand's scene (cells and hull) at most 25 times a second of sensor
/// time: a display's rate, where every HandState (250 Hz) would make the
/// scene most of the file.
pub const HAND_SCENE_PERIOD_NS: u64 = 40_000_000;
/// The frame everything hangs from: the arm's base frame.
pub const WORLD: &str = "world";

#[derive(Serialize)]
struct Time {
    sec: u64,
    nsec: u32,
}

fn time(ns: u64) -> Time {
    Time {
        sec: ns / 1_000_000_000,
        nsec: (ns % 1_000_000_000) as u32,
    }
}

#[derive(Serialize)]
struct Vec3 {
    x: f64,
    y: f64,
    z: f64,
}

/// Lengths and rotations to a millionth (a micrometre): a drawing needs no
/// more, and the shortest form of a rounded number is short. The readings
/// themselves are on our own channels, unrounded.
fn r6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

fn v3(v: [f64; 3]) -> Vec3 {
    Vec3 {
        x: r6(v[0]),
        y: r6(v[1]),
        z: r6(v[2]),
    }
}

#[derive(Serialize)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Serialize)]
struct Pose {
    position: Vec3,
    orientation: Quat,
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords;
    Pose {
        position: v3([t.x, t.y, t.z]),
        orientation: Quat {
            x: r6(q.x),
            y: r6(q.y),
            z: r6(q.z),
            w: r6(q.w),
        },
    }
}

fn at(p: [f64; 3]) -> Pose {
    pose(&Isometry3::translation(p[0], p[1], p[2]))
}

#[derive(Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

fn color(rgb: [u8; 3], a: f64) -> Color {
    // A thousandth is finer than a colour's byte.
    let c = |v: f64| (v * 1e3).round() / 1e3;
    Color {
        r: c(rgb[0] as f64 / 255.0),
        g: c(rgb[1] as f64 / 255.0),
        b: c(rgb[2] as f64 / 255.0),
        a,
    }
}

#[derive(Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: String,
    child_frame_id: String,
    translation: Vec3,
    rotation: Quat,
}

#[derive(Serialize)]
struct FrameTransforms {
    transforms: Vec<FrameTransform>,
}

fn transform(ns: u64, parent: &str, child: &str, iso: &Isometry3<f64>) -> FrameTransform {
    let Pose {
        position,
        orientation,
    } = pose(iso);
    FrameTransform {
        timestamp: time(ns),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: position,
        rotation: orientation,
    }
}

/// A cube or a sphere (same fields in Foxglove's schemas).
#[derive(Serialize)]
struct Solid {
    pose: Pose,
    size: Vec3,
    color: Color,
}

#[derive(Serialize)]
struct Triangles {
    pose: Pose,
    points: Vec<Vec3>,
    color: Color,
    colors: Vec<Color>,
    indices: Vec<u32>,
}

#[derive(Serialize)]
struct Duration {
    sec: i64,
    nsec: u32,
}

#[derive(Serialize)]
struct KeyValue {
    key: String,
    value: String,
}

/// Primitives this scene never draws: always empty.
type None_ = Vec<()>;

#[derive(Serialize)]
struct Entity {
    timestamp: Time,
    frame_id: String,
    id: String,
    /// Zero: until replaced by the next entity of the same id.
    lifetime: Duration,
    frame_locked: bool,
    metadata: Vec<KeyValue>,
    arrows: None_,
    cubes: Vec<Solid>,
    spheres: Vec<Solid>,
    cylinders: None_,
    lines: None_,
    triangles: Vec<Triangles>,
    texts: None_,
    models: None_,
}

fn entity(ns: u64, frame: &str, id: &str) -> Entity {
    Entity {
        timestamp: time(ns),
        frame_id: frame.into(),
        id: id.into(),
        lifetime: Duration { sec: 0, nsec: 0 },
        frame_locked: frame != WORLD,
        metadata: Vec::new(),
        arrows: Vec::new(),
        cubes: Vec::new(),
        spheres: Vec::new(),
        cylinders: Vec::new(),
        lines: Vec::new(),
        triangles: Vec::new(),
        texts: Vec::new(),
        models: Vec::new(),
    }
}

#[derive(Serialize)]
struct SceneUpdate {
    deletions: None_,
    entities: Vec<Entity>,
}

fn json<T: Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).expect("the scene's types serialise")
}

/// The frame id of a finger link.
pub fn link_frame(f: Finger, outer: bool) -> String {
    format!(
        "hand/f{}/{}",
        f.index() + 1,
        if outer { "outer" } else { "inner" }
    )
}

/// Builds the Foxglove messages of one robot's messages.
#[derive(Clone, Debug)]
pub struct FoxgloveScene {
    hand: HandModel,
    arm: ArmModel,
    /// Pressure at the top of the colour scale, N/cm^2.
    full_scale: f64,
    last_hand_scene: Option<u64>,
}

impl Default for FoxgloveScene {
    fn default() -> Self {
        FoxgloveScene {
            hand: HandModel::default(),
            arm: ArmModel::default(),
            full_scale: colour::PRESSURE_FULL_SCALE,
            last_hand_scene: None,
        }
    }
}

impl FoxgloveScene {
    /// The arm's frames at an ArmState.
    pub fn arm_transforms(&self, a: &ArmState) -> Vec<u8> {
        let fk = self.arm.forward(&a.q);
        let ns = a.stamp_ns;
        let mut out = Vec::with_capacity(8);
        out.push(transform(ns, WORLD, "ur5e/base", &Isometry3::identity()));
        let names = [
            "ur5e/link1",
            "ur5e/link2",
            "ur5e/link3",
            "ur5e/link4",
            "ur5e/link5",
            "ur5e/flange",
        ];
        let mut parent = ("ur5e/base", Isometry3::identity());
        for (name, link) in names.iter().zip(fk.links.iter()) {
            out.push(transform(ns, parent.0, name, &(parent.1.inverse() * link)));
            parent = (name, *link);
        }
        out.push(transform(
            ns,
            "ur5e/flange",
            "hand/palm",
            &self.arm.mount_iso(),
        ));
        json(&FrameTransforms { transforms: out })
    }

    /// The finger links' frames at a HandState, and the hand's scene when
    /// one is due.
    pub fn hand(&mut self, h: &HandState) -> (Vec<u8>, Option<Vec<u8>>) {
        let p = self.hand.forward(&h.joints);
        let ns = h.stamp_ns;
        let mut out = Vec::with_capacity(6);
        for f in Finger::ALL {
            let fp = &p.fingers[f.index()];
            out.push(transform(ns, "hand/palm", &link_frame(f, false), &fp.inner));
            out.push(transform(
                ns,
                &link_frame(f, false),
                &link_frame(f, true),
                &(fp.inner.inverse() * fp.outer),
            ));
        }
        let due = self
            .last_hand_scene
            .is_none_or(|t| ns < t || ns >= t + HAND_SCENE_PERIOD_NS);
        let scene = due.then(|| {
            self.last_hand_scene = Some(ns);
            let pads = [&h.tactile.palm, &h.tactile.f1, &h.tactile.f2, &h.tactile.f3];
            let mut entities = Vec::with_capacity(5);
            for (pad, values) in Pad::ALL.into_iter().zip(pads) {
                let frame = match pad.finger() {
                    None => "hand/palm".to_string(),
                    Some(f) => link_frame(f, true),
                };
                let mut e = entity(ns, &frame, &format!("tactile/{}", pad.name()));
                e.cubes = self
                    .hand
                    .tactile
                    .cell_boxes(pad)
                    .into_iter()
                    .zip(values.iter())
                    .map(|((c, half), v)| Solid {
                        pose: at(c),
                        size: v3(half.map(|x| 2.0 * x)),
                        color: color(colour::pressure(v / self.full_scale), 1.0),
                    })
                    .collect();
                entities.push(e);
            }
            let mut volume = entity(ns, "hand/palm", "grasp_volume");
            if let Some(hull) = Hull::of_points(&self.hand.grasp_points(&p)) {
                volume.triangles.push(Triangles {
                    pose: at([0.0; 3]),
                    points: hull.vertices().map(v3).collect(),
                    color: color([80, 160, 255], 0.35),
                    colors: Vec::new(),
                    indices: hull.triangles.iter().flatten().copied().collect(),
                });
            }
            entities.push(volume);
            json(&SceneUpdate {
                deletions: Vec::new(),
                entities,
            })
        });
        (json(&FrameTransforms { transforms: out }), scene)
    }

    /// The bin and the objects at a SceneState.
    pub fn scene(&self, s: &SceneState) -> Vec<u8> {
        let ns = s.stamp_ns;
        let [w, d, h] = s.bin_size;
        let o = s.bin_origin;
        let t = 0.004;
        let mut bin = entity(ns, WORLD, "bin");
        let slab = |c: [f64; 3], size: [f64; 3]| Solid {
            pose: at([o[0] + c[0], o[1] + c[1], o[2] + c[2]]),
            size: v3(size),
            color: color(colour::BIN, 0.35),
        };
        bin.cubes = vec![
            slab([0.0, 0.0, -t / 2.0], [w, d, t]),
            slab([(w + t) / 2.0, 0.0, h / 2.0], [t, d, h]),
            slab([-(w + t) / 2.0, 0.0, h / 2.0], [t, d, h]),
            slab([0.0, (d + t) / 2.0, h / 2.0], [w + 2.0 * t, t, h]),
            slab([0.0, -(d + t) / 2.0, h / 2.0], [w + 2.0 * t, t, h]),
        ];
        let mut objects = entity(ns, WORLD, "objects");
        for ob in s.objects.as_slice() {
            let q = ob.orientation;
            let solid = Solid {
                pose: Pose {
                    position: v3(ob.position),
                    orientation: Quat {
                        x: r6(q[0]),
                        y: r6(q[1]),
                        z: r6(q[2]),
                        w: r6(q[3]),
                    },
                },
                size: v3([ob.size; 3]),
                color: color(if ob.held { colour::HELD } else { colour::FREE }, 1.0),
            };
            if ob.kind.is_sphere() {
                objects.spheres.push(solid);
            } else {
                objects.cubes.push(solid);
            }
        }
        json(&SceneUpdate {
            deletions: Vec::new(),
            entities: vec![bin, objects],
        })
    }
}
