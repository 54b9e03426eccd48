use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const EPS: f64 = 1e-9;

fn close(a: Point3<f64>, b: [f64; 3], tol: f64) {
    let d = (a - Point3::from(b)).norm();
    assert!(d < tol, "{a:?} vs {b:?} (off by {d})");
}

fn deg(joints: [f64; 7]) -> [f64; 7] {
    joints.map(f64::to_radians)
}

#[test]
fn open_hand_matches_the_dh_table_by_hand() {
    let h = HandModel::default();
    let pose = h.forward(&[0.0; 7]);
    let [f1, f2, f3] = pose.fingers;
    // Knuckles: F3 on +y, F1/F2 on -y, F1 at -x.
    close(f3.m(), [0.0, 0.05, 0.084], EPS);
    close(f1.m(), [-0.025, -0.05, 0.084], EPS);
    close(f2.m(), [0.025, -0.05, 0.084], EPS);
    // Open fingers lie flat, pointing away from the palm centre.
    close(f3.d(), [0.0, 0.12, 0.084], EPS);
    close(f1.d(), [-0.025, -0.12, 0.084], EPS);
    // The outer link is bent by phi3 = 42 deg towards +z; P sits d3 on the
    // inner face: y = 0.12 + 0.05 cos42 - 0.0095 sin42, z = 0.084 + 0.05
    // sin42 + 0.0095 cos42.
    let (s, c) = 42f64.to_radians().sin_cos();
    close(
        f3.p(),
        [
            0.0,
            0.12 + 0.05 * c - 0.0095 * s,
            0.084 + 0.05 * s + 0.0095 * c,
        ],
        EPS,
    );
    close(
        f2.p(),
        [
            0.025,
            -(0.12 + 0.05 * c - 0.0095 * s),
            0.084 + 0.05 * s + 0.0095 * c,
        ],
        EPS,
    );
}

#[test]
fn closing_curls_fingers_up_and_over_the_palm() {
    let h = HandModel::default();
    let pose = h.forward(&deg([0.0, 90.0, 0.0, 90.0, 0.0, 90.0, 0.0]));
    let [f1, f2, f3] = pose.fingers;
    close(f3.d(), [0.0, 0.05, 0.154], EPS);
    close(f1.d(), [-0.025, -0.05, 0.154], EPS);
    close(f2.d(), [0.025, -0.05, 0.154], EPS);
    // Past vertical, the bent outer links lean towards the palm centre.
    assert!(f3.p().y < 0.05 && f1.p().y > -0.05 && f2.p().y > -0.05);
}

#[test]
fn spread_turns_f1_and_f2_oppositely_and_leaves_f3() {
    let h = HandModel::default();
    let pose = h.forward(&deg([90.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
    let [f1, f2, f3] = pose.fingers;
    close(f2.m(), [0.075, 0.0, 0.084], EPS);
    close(f1.m(), [-0.075, 0.0, 0.084], EPS);
    close(f3.m(), [0.0, 0.05, 0.084], EPS);
    // At 180 deg both point to the F3 side.
    let pose = h.forward(&deg([180.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
    close(pose.fingers[0].m(), [-0.025, 0.05, 0.084], EPS);
    close(pose.fingers[1].m(), [0.025, 0.05, 0.084], EPS);
}

/// Moving one reading moves exactly the points that hang on it: catches a
/// swapped joint order.
#[test]
fn each_reading_moves_only_its_own_links() {
    let h = HandModel::default();
    let base = deg([30.0, 40.0, 10.0, 50.0, 12.0, 60.0, 14.0]);
    let p0 = h.grasp_points(&h.forward(&base));
    // Which of M1 M2 M3 D1 D2 D3 P1 P2 P3 must move for each reading.
    let expect: [[bool; 9]; 7] = [
        [true, true, false, true, true, false, true, true, false],
        [false, false, false, true, false, false, true, false, false],
        [false, false, false, false, false, false, true, false, false],
        [false, false, false, false, true, false, false, true, false],
        [false, false, false, false, false, false, false, true, false],
        [false, false, false, false, false, true, false, false, true],
        [false, false, false, false, false, false, false, false, true],
    ];
    for (i, moves) in expect.iter().enumerate() {
        let mut j = base;
        j[i] += 0.1;
        let p1 = h.grasp_points(&h.forward(&j));
        for k in 0..9 {
            let moved = (p1[k] - p0[k]).norm() > 1e-6;
            assert_eq!(moved, moves[k], "reading {} point {k}", joint::NAMES[i]);
        }
    }
}

#[test]
fn link_lengths_are_preserved() {
    let h = HandModel::default();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..200 {
        let j = random_joints(&h, &mut rng);
        for f in h.forward(&j).fingers {
            assert!(((f.d() - f.m()).norm() - 0.07).abs() < EPS);
            let dp = (f.p() - f.d()).norm();
            assert!((dp - (0.05f64.powi(2) + 0.0095f64.powi(2)).sqrt()).abs() < EPS);
        }
    }
}

fn random_joints(h: &HandModel, rng: &mut ChaCha8Rng) -> [f64; 7] {
    std::array::from_fn(|i| {
        let r = h.limits.of(i);
        rng.random_range(r.min..=r.max)
    })
}

#[test]
fn layouts_are_the_bh8_282s() {
    let h = HandModel::default();
    let palm = &h.tactile.palm;
    assert_eq!(palm.len(), 24);
    let per_row: Vec<usize> = (0..4)
        .map(|r| palm.iter().filter(|c| c.row == r).count())
        .collect();
    assert_eq!(per_row, [5, 7, 7, 5]);
    // First row is on the F3 side, left to right.
    assert!((palm[0].centre[0] + 0.022).abs() < EPS && (palm[0].centre[1] - 0.0159).abs() < EPS);
    assert!((palm[5].centre[0] + 0.033).abs() < EPS && (palm[5].centre[1] - 0.0053).abs() < EPS);
    assert!((palm[23].centre[0] - 0.022).abs() < EPS && (palm[23].centre[1] + 0.0159).abs() < EPS);
    let f = &h.tactile.finger;
    assert_eq!(f.len(), 24);
    for (i, c) in f.iter().enumerate() {
        assert_eq!((c.row, c.col), (i / 3, i % 3));
    }
    assert!((f[0].centre[0] - 0.02225).abs() < EPS);
    assert!((f[23].centre[0] - 0.0554).abs() < EPS);
    assert!((f[0].centre[2] - 0.0052).abs() < EPS && (f[2].centre[2] + 0.0052).abs() < EPS);
    // Rows get closer towards the tip.
    let pitch = |r: usize| f[3 * (r + 1)].centre[0] - f[3 * r].centre[0];
    assert!((pitch(0) - 0.0055).abs() < EPS && pitch(6) < pitch(0));
    assert!((f[0].area_cm2() - 0.55 * 0.47).abs() < 1e-9);
    assert!((palm[0].area_cm2() - 1.0 * 0.97).abs() < 1e-9);
}

#[test]
fn every_cell_lies_on_its_link_surface_with_an_outward_normal() {
    let h = HandModel::default();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..200 {
        let j = random_joints(&h, &mut rng);
        let pose = h.forward(&j);
        let cells = h.tactile_cells(&pose);
        assert_eq!(cells.len(), 96);
        for c in &cells {
            let frame = h.pad_frame(&pose, c.pad);
            let body = h.pad_body(c.pad);
            let local = frame.inverse() * Point3::from(c.centre);
            assert!(body.on_surface(&local, 1e-9), "{c:?} not on {body:?}");
            let face = body.face_normal(&local, 1e-9).unwrap();
            let n = Vector3::from(c.normal);
            assert!((frame.rotation * face - n).norm() < 1e-9, "{c:?}");
            // Outward: from the body's centre through the cell.
            let centre = frame * Point3::from(body.centre);
            assert!((Point3::from(c.centre) - centre).dot(&n) > 0.0);
            // The cell's patch stays on its face.
            let along = if c.pad == Pad::Palm { [0, 1] } else { [0, 2] };
            for (k, axis) in along.into_iter().enumerate() {
                let lim = body.half_extents[axis] + 1e-9;
                assert!((local[axis] - body.centre[axis]).abs() + c.size[k] / 2.0 <= lim + 0.0);
            }
        }
    }
}

#[test]
fn closed_finger_pads_face_into_the_grasp() {
    let h = HandModel::default();
    let pose = h.forward(&deg([0.0, 90.0, 0.0, 90.0, 0.0, 90.0, 0.0]));
    for c in h.tactile_cells(&pose) {
        match c.pad {
            Pad::Palm => assert_eq!(c.normal, [0.0, 0.0, 1.0]),
            Pad::F3 => assert!(c.normal[1] < -0.5, "{c:?}"),
            Pad::F1 | Pad::F2 => assert!(c.normal[1] > 0.5, "{c:?}"),
        }
    }
}

#[test]
fn coupling_is_one_to_three_until_breakaway() {
    let d = FingerDrive::default();
    let theta = 60f64.to_radians();
    let motor = d.motor_for_inner(theta);
    let (inner, outer) = d.links(motor, Clutch::Engaged);
    assert!((inner - theta).abs() < EPS && (outer - theta / 3.0).abs() < EPS);
    // After breakaway at 60 deg the inner holds, the outer takes the travel.
    let (inner, outer2) = d.links(motor + 10.0, Clutch::BrokenAway { inner: theta });
    assert!((inner - theta).abs() < EPS);
    assert!((outer2 - outer - 10.0 * (1.0 / 125.0 + 1.0 / 375.0)).abs() < EPS);
    // The encoder relation gives the same outer angle.
    assert!((d.outer_from_encoders(motor + 10.0, theta) - outer2).abs() < EPS);
}

#[test]
fn out_of_range_readings_name_the_joint() {
    let h = HandModel::default();
    assert!(h.check_joints(&[0.0; 7]).is_ok());
    let mut j = [0.0; 7];
    j[joint::F2_OUTER] = 1.0;
    let e = h.check_joints(&j).unwrap_err();
    assert_eq!(e.name, "f2_outer");
    assert!(
        e.to_string().contains("f2_outer") && e.to_string().contains("48.0"),
        "{e}"
    );
    j = [0.0; 7];
    j[joint::SPREAD] = -0.1;
    assert_eq!(h.check_joints(&j).unwrap_err().name, "spread");
    j = [0.0; 7];
    j[joint::F3_INNER] = f64::NAN;
    assert_eq!(h.check_joints(&j).unwrap_err().name, "f3_inner");
}

#[test]
fn the_model_round_trips_as_config() {
    let h = HandModel::default();
    let text = serde_json::to_string(&h).unwrap();
    let back: HandModel = serde_json::from_str(&text).unwrap();
    assert_eq!(back, h);
}

#[test]
fn a_tally_counts_frames_by_their_furthest_joint_outside_its_range() {
    let lim = JointLimits::default();
    let mut t = RangeTally::default();
    assert_eq!(t.within_1deg(), 1.0);
    let mut j = [0.0; 7];
    j[joint::F1_INNER] = 1.0;
    t.add(&lim, &j);
    assert_eq!(lim.beyond(&j), 0.0);
    // An outer link 2 deg past its 48 deg stop, an inner 0.5 deg below 0.
    j[joint::F2_OUTER] = 50f64.to_radians();
    j[joint::F3_INNER] = -0.5f64.to_radians();
    assert!((lim.beyond(&j).to_degrees() - 2.0).abs() < 1e-9);
    t.add(&lim, &j);
    j[joint::SPREAD] = -4f64.to_radians();
    t.add(&lim, &j);
    assert_eq!((t.frames, t.beyond_1deg, t.beyond_3deg), (3, 2, 1));
    assert!((t.worst_deg - 4.0).abs() < 1e-9);
    assert!((t.within_1deg() - 1.0 / 3.0).abs() < 1e-12);
    let mut both = t;
    both.merge(&t);
    assert_eq!((both.frames, both.beyond_1deg), (6, 4));
    j[joint::F1_OUTER] = f64::NAN;
    t.add(&lim, &j);
    assert_eq!(t.worst_deg, f64::INFINITY);
}

#[test]
fn the_hull_of_a_box_far_from_the_origin_has_its_volume_and_its_corners() {
    // 2 x 3 x 4 cm, a metre away: centred before parry's f32 hull.
    let o = [1.0, -0.5, 0.8];
    let mut pts: Vec<[f64; 3]> = (0..8)
        .map(|i| {
            [
                o[0] + 0.02 * (i & 1) as f64,
                o[1] + 0.03 * ((i >> 1) & 1) as f64,
                o[2] + 0.04 * ((i >> 2) & 1) as f64,
            ]
        })
        .collect();
    pts.push([o[0] + 0.01, o[1] + 0.015, o[2] + 0.02]); // inside
    let h = Hull::of(&pts).unwrap();
    assert!(
        (h.volume() - 0.02 * 0.03 * 0.04).abs() < 1e-9,
        "{}",
        h.volume()
    );
    assert_eq!(h.vertices().count(), 8);
    for v in h.vertices() {
        assert!(
            pts[..8]
                .iter()
                .any(|p| (0..3).all(|k| (p[k] - v[k]).abs() < 1e-6)),
            "{v:?}"
        );
    }
    // Too few points, or all on a plane: no hull, or one without volume.
    assert!(Hull::of(&pts[..3]).is_none());
    let flat: Vec<[f64; 3]> = pts[..4].to_vec();
    assert!(Hull::of(&flat).map_or(0.0, |h| h.volume()) < 1e-12);
}
