//! The pick protocols on small piles: what each counts, the same piles
//! for every policy, the refusals.

use std::path::PathBuf;

use handful_bridge::sim::{SimConfig, SimWorld, Simulator};
use handful_collect::PreGraspStats;
use handful_core::msg::ObjectKind;
use handful_estimator::model::Model;
use handful_pick::policy::PreGraspChoice;
use handful_pick::{aim, check, check_model, run_pick, Aim, PickRequest, PolicyName, Protocol};

/// A first pass of three pre-grasps: one that most often held something
/// (mostly three), one that most often held exactly one, one with a
/// single trial (not trusted).
fn stats() -> Vec<PreGraspStats> {
    vec![
        PreGraspStats {
            shape: [0.0, 30.0, 30.0, 30.0],
            held: vec![4, 5, 1],
        },
        PreGraspStats {
            shape: [40.0, 60.0, 60.0, 60.0],
            held: vec![0, 2, 3, 5],
        },
        PreGraspStats {
            shape: [80.0, 90.0, 90.0, 90.0],
            held: vec![0, 0, 1],
        },
    ]
}

fn request(protocol: Protocol, goal: u32, policies: &[PolicyName]) -> PickRequest {
    PickRequest {
        count: 40,
        trials: 3,
        seed: 21,
        policies: policies.to_vec(),
        jobs: 2,
        ..PickRequest::new(protocol, goal)
    }
}

fn ball_model() -> Model {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/ball");
    Model::load(&dir, ObjectKind::Ball).expect("the shipped ball model")
}

#[test]
fn each_policy_chooses_its_pre_grasp_from_the_first_pass() {
    let s = stats();
    assert_eq!(
        PreGraspChoice::new(&s, 3).choose(PolicyName::Lift, 1),
        Some([40.0, 60.0, 60.0, 60.0])
    );
    assert_eq!(
        PreGraspChoice::new(&s, 3).choose(PolicyName::Table, 1),
        Some([0.0, 30.0, 30.0, 30.0])
    );
    assert_eq!(
        PreGraspChoice::new(&s, 3).choose(PolicyName::Table, 3),
        Some([40.0, 60.0, 60.0, 60.0])
    );
    // The one-trial pre-grasp is trusted only when asked to be.
    assert_eq!(
        PreGraspChoice::new(&s, 3).choose(PolicyName::Table, 2),
        Some([40.0, 60.0, 60.0, 60.0])
    );
    assert_eq!(
        PreGraspChoice::new(&s, 1).choose(PolicyName::Table, 2),
        Some([80.0, 90.0, 90.0, 90.0])
    );
    assert_eq!(
        PreGraspChoice::new(&s, 100).choose(PolicyName::Table, 1),
        None
    );
}

#[test]
fn table_ranks_a_pre_grasp_with_its_grid_neighbours_trials() {
    let at = |shape: [f64; 4], held: &[u64]| PreGraspStats {
        shape,
        held: held.to_vec(),
    };
    let s = vec![
        // Ten of ten held exactly one, its neighbours on the grid none.
        at([60.0, 36.0, 48.0, 84.0], &[0, 10]),
        at([80.0, 36.0, 48.0, 84.0], &[10]),
        at([60.0, 42.0, 48.0, 78.0], &[10]),
        // Eight of ten, and as many round it.
        at([0.0, 60.0, 60.0, 60.0], &[2, 8]),
        at([0.0, 60.0, 66.0, 60.0], &[2, 8]),
        at([20.0, 60.0, 60.0, 60.0], &[3, 7]),
    ];
    let choice = PreGraspChoice::new(&s, 3);
    assert_eq!(
        choice.choose(PolicyName::Table, 1),
        Some([0.0, 60.0, 60.0, 60.0])
    );
    // The baseline keeps its definition: the best own rate.
    assert_eq!(
        choice.choose(PolicyName::Lift, 1),
        Some([60.0, 36.0, 48.0, 84.0])
    );
}

#[test]
fn a_run_grasps_in_the_first_passs_piles_unless_told_otherwise() {
    let table = |pile_count| handful_collect::PreGraspTable {
        objects: ObjectKind::Cube,
        pile_count,
        pre_grasps: stats(),
    };
    assert_eq!(handful_pick::pile_for(&table(Some(250)), None), (250, None));
    let (count, warning) = handful_pick::pile_for(&table(Some(250)), Some(150));
    assert_eq!(count, 150);
    let w = warning.expect("a warning");
    assert!(
        w.contains("piles of 250") && w.contains("piles of 150"),
        "{w}"
    );
    assert_eq!(
        handful_pick::pile_for(&table(None), None),
        (handful_bridge::sim::config::DEFAULT_PILE_COUNT, None)
    );
}

#[test]
fn opo_counts_one_lift_per_trial_on_the_same_piles_for_every_policy() {
    let s = stats();
    let req = request(Protocol::Opo, 3, &[PolicyName::Lift, PolicyName::Table]);
    let report = run_pick(&req, &s, None, &|_, _| {}).expect("runs");
    assert_eq!(report.policies.len(), 2);
    let lift = &report.policies["lift"];
    let table = &report.policies["table"];
    for r in [lift, table] {
        assert_eq!(r.trials, 3);
        assert_eq!(r.lifts, 3);
        assert_eq!(r.transfers, 0);
        assert_eq!(r.counts.values().sum::<u64>(), 3);
        assert_eq!(r.successes, r.counts.get(&3).copied().unwrap_or(0));
        assert!((r.success_rate - r.successes as f64 / 3.0).abs() < 1e-12);
        assert!(r.ci95[0] <= r.success_rate && r.success_rate <= r.ci95[1]);
        let rmse = (r
            .counts
            .iter()
            .map(|(c, n)| *n as f64 * ((*c as f64 - 3.0) / 3.0).powi(2))
            .sum::<f64>()
            / 3.0)
            .sqrt();
        assert!((r.picking_accuracy - rmse).abs() < 1e-12);
        assert!(r.sim_seconds > 0.0);
    }
    // For three, both choose the same pre-grasp: on the same piles, the
    // same outcomes.
    assert_eq!(lift.pre_grasp, table.pre_grasp);
    assert_eq!(lift.counts, table.counts);
    // The same request with one worker gives the same report.
    let one = run_pick(&PickRequest { jobs: 1, ..req }, &s, None, &|_, _| {}).expect("runs");
    assert_eq!(one.policies, report.policies);
}

#[test]
fn apt_moves_objects_round_by_round_and_pta_empties_the_bin() {
    let s = stats();
    let apt = run_pick(
        &PickRequest {
            per_round: 2,
            ..request(Protocol::Apt, 4, &[PolicyName::Table])
        },
        &s,
        None,
        &|_, _| {},
    )
    .expect("runs");
    let r = &apt.policies["table"];
    assert_eq!(apt.per_round, Some(2));
    assert!(r.lifts >= 3, "at least one round a trial: {r:?}");
    assert!(r.transfers <= r.lifts);
    for (count, n) in &r.counts {
        // A trial ends on reaching the goal, or over it, or out of rounds.
        assert!(
            *count >= 4 || r.stopped.values().sum::<u64>() >= *n,
            "{r:?}"
        );
    }
    assert_eq!(r.successes, r.counts.get(&4).copied().unwrap_or(0));

    let pta = run_pick(
        &PickRequest {
            per_round: 2,
            trials: 2,
            ..request(Protocol::Pta, 5, &[PolicyName::Table])
        },
        &s,
        None,
        &|_, _| {},
    )
    .expect("runs");
    assert_eq!(pta.pile_count, 5);
    let r = &pta.policies["table"];
    // Five objects never take fewer than three rounds of two.
    assert!(r.lifts >= 2 * 3, "{r:?}");
    let emptied: u64 = r.counts.get(&5).copied().unwrap_or(0);
    assert!(r.successes <= emptied);
}

#[test]
fn the_estimate_driven_policies_read_the_model_and_act() {
    let s = stats();
    let model = ball_model();
    let req = PickRequest {
        trials: 2,
        ..request(
            Protocol::Opo,
            1,
            &[
                PolicyName::Table,
                PolicyName::Regrasp,
                PolicyName::ClosedLoop,
            ],
        )
    };
    let report = run_pick(&req, &s, Some(&model), &|_, _| {}).expect("runs");
    assert_eq!(report.model.as_deref(), Some(model.version.as_str()));
    let table = &report.policies["table"];
    assert_eq!((table.regrasps, table.releases), (0, 0));
    for name in ["regrasp", "closed-loop"] {
        let r = &report.policies[name];
        assert_eq!(r.lifts, 2);
        assert_eq!(r.pre_grasp, table.pre_grasp);
    }
    assert_eq!(report.policies["regrasp"].releases, 0);
}

#[test]
fn goals_policies_and_models_that_cannot_work_are_refused_by_name() {
    let s = stats();
    let m = ball_model();
    let cases: Vec<(PickRequest, Option<&Model>, &[PreGraspStats], &str)> = vec![
        (
            request(Protocol::Opo, 0, &[PolicyName::Lift]),
            None,
            &s,
            "--goal 0",
        ),
        (
            request(Protocol::Opo, 5, &[PolicyName::Lift]),
            None,
            &s,
            "1 to 4",
        ),
        (
            request(Protocol::Apt, 41, &[PolicyName::Lift]),
            None,
            &s,
            "holds only 40",
        ),
        (
            PickRequest {
                per_round: 3,
                ..request(Protocol::Apt, 2, &[PolicyName::Lift])
            },
            None,
            &s,
            "more than the goal",
        ),
        (
            PickRequest {
                per_round: 0,
                ..request(Protocol::Pta, 5, &[PolicyName::Lift])
            },
            None,
            &s,
            "--per-round 0",
        ),
        (
            request(Protocol::Opo, 1, &[PolicyName::ClosedLoop]),
            None,
            &s,
            "need a model",
        ),
        (
            request(Protocol::Opo, 1, &[PolicyName::Lift]),
            None,
            &[],
            "first-pass",
        ),
        (
            PickRequest {
                objects: ObjectKind::Cube,
                ..request(Protocol::Opo, 1, &[PolicyName::Release])
            },
            Some(&m),
            &s,
            "is for ball",
        ),
    ];
    for (req, model, stats, says) in cases {
        let err = check(&req, stats)
            .and_then(|_| check_model(&req, model))
            .expect_err("refused");
        assert!(err.to_string().contains(says), "{err} (wanted {says:?})");
    }
    let err = "grab".parse::<PolicyName>().expect_err("unknown");
    assert!(err.contains("closed-loop"), "{err}");
    assert!("xyz".parse::<Protocol>().is_err());
}

#[test]
fn aimed_at_the_objects_the_hand_goes_where_they_are_as_far_as_it_fits() {
    let cfg = SimConfig::default().with_pile(ObjectKind::Ball, 12);
    let sim = Simulator::new(cfg.clone());
    let (_, mut pile) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, 4).unwrap();
    // Every object pushed 8 cm towards +x (inside the bin still).
    for o in &mut pile.objects {
        o.position[0] = (o.position[0] + 0.08).min(cfg.bin.origin[0] + 0.13);
    }
    let shape = [40.0, 60.0, 60.0, 60.0];
    let centre = aim(Aim::Centre, &sim, shape, &pile);
    assert_eq!((centre.x, centre.y), (cfg.bin.origin[0], cfg.bin.origin[1]));
    let aimed = aim(Aim::Objects, &sim, shape, &pile);
    assert!(
        aimed.x > centre.x + 0.02,
        "{} against {}",
        aimed.x,
        centre.x
    );
    sim.check_plan(&aimed, &pile)
        .expect("the hand fits where it is aimed");
    assert_eq!("objects".parse::<Aim>(), Ok(Aim::Objects));
    assert!("corner"
        .parse::<Aim>()
        .unwrap_err()
        .contains("centre, objects"));
}
