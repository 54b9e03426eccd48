//! The trial-log reader and `recover` under damaged input (proptest; more
//! cases with PROPTEST_CASES=N): flipped, inserted and deleted bytes,
//! cuts, and spliced-in record headers with absurd lengths, in files of
//! each compression. Both give what they can read and name problems; they
//! never panic, and recover's output always reads back complete.

use std::io::Cursor;
use std::sync::OnceLock;

use handful_core::msg::{HandState, TrialEvent, TrialPhase};
use handful_core::sink::MessageSink;
use handful_recorder::*;
use proptest::prelude::*;

/// A three-trial log of about 300 hand states (several chunks), per
/// compression.
fn log(compression: usize) -> &'static [u8] {
    static LOGS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    &LOGS.get_or_init(|| {
        [Compression::Zstd, Compression::Lz4, Compression::None]
            .into_iter()
            .map(|c| {
                let session = SessionInfo::new("lab1".parse().unwrap(), "ideal", Some(1));
                let mut buf = Cursor::new(Vec::new());
                let mut w = TrialLogWriter::new(&mut buf, session, c).unwrap();
                for trial in 0..3u64 {
                    for phase in [TrialPhase::Start, TrialPhase::Closed, TrialPhase::End] {
                        w.trial_event(&TrialEvent {
                            trial_id: trial,
                            phase,
                            stamp_ns: trial * 1_000_000,
                            label: (phase == TrialPhase::End).then_some(trial as u32).into(),
                            ..TrialEvent::default()
                        });
                        for k in 0..33u64 {
                            let mut h = HandState {
                                seq: trial * 100 + k,
                                stamp_ns: trial * 1_000_000 + k,
                                ..HandState::default()
                            };
                            h.tactile.palm[(k % 24) as usize] = k as f64 * 0.25;
                            w.hand_state(&h);
                        }
                    }
                }
                w.finish().unwrap();
                buf.into_inner()
            })
            .collect()
    })[compression]
}

#[derive(Clone, Debug)]
enum Damage {
    Flip(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Cut(usize),
    /// A record header (opcode, little-endian length) at a place.
    Header(usize, u8, u64),
}

fn damage() -> impl Strategy<Value = Vec<Damage>> {
    prop::collection::vec(
        prop_oneof![
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Damage::Flip(i, b)),
            (any::<usize>(), prop::collection::vec(any::<u8>(), 1..32))
                .prop_map(|(i, b)| Damage::Insert(i, b)),
            (any::<usize>(), 1usize..4096).prop_map(|(i, n)| Damage::Delete(i, n)),
            any::<usize>().prop_map(Damage::Cut),
            (any::<usize>(), 0u8..0x12, any::<u64>()).prop_map(|(i, o, n)| Damage::Header(i, o, n)),
        ],
        1..5,
    )
}

fn apply(mut v: Vec<u8>, ds: &[Damage]) -> Vec<u8> {
    for d in ds {
        let n = v.len();
        if n <= 8 {
            break;
        }
        // The magic stays: a file without it is refused up front (tested
        // in trial_log.rs).
        let at = |i: usize| 8 + i % (n - 8);
        match d {
            Damage::Flip(i, b) => v[at(*i)] ^= b | 1,
            Damage::Insert(i, b) => {
                let a = at(*i);
                v.splice(a..a, b.iter().copied());
            }
            Damage::Delete(i, k) => {
                let a = at(*i);
                v.drain(a..(a + k).min(n));
            }
            Damage::Cut(i) => v.truncate(at(*i)),
            Damage::Header(i, op, len) => {
                let a = at(*i);
                let mut h = vec![*op];
                h.extend_from_slice(&len.to_le_bytes());
                let end = (a + h.len()).min(n);
                v.splice(a..end, h);
            }
        }
    }
    v
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn a_damaged_log_reads_what_it_can(which in 0usize..3, ds in damage()) {
        let bytes = apply(log(which).to_vec(), &ds);
        let mut n = 0u64;
        let scan = scan(&bytes, "damaged.mcap", &mut |_| n += 1).unwrap();
        prop_assert!(n <= scan.messages);
        // Damage that leaves the file whole is possible (a flipped byte in
        // a message's JSON), so only a cut must be reported.
        if bytes.len() < log(which).len() && !scan.complete {
            prop_assert!(!scan.problems.is_empty());
        }
    }

    #[test]
    fn recover_of_a_damaged_log_always_writes_a_complete_file(which in 0usize..3, ds in damage()) {
        let bytes = apply(log(which).to_vec(), &ds);
        let dir = std::env::temp_dir().join(format!("handful-fuzz-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let tag = format!("{:?}", std::thread::current().id()).replace(['(', ')'], "");
        let (input, output) = (dir.join(format!("{tag}-in.mcap")), dir.join(format!("{tag}-out.mcap")));
        std::fs::write(&input, &bytes).unwrap();
        let _ = std::fs::remove_file(&output);
        let rep = match recover::recover(&input, &output) {
            Ok(rep) => rep,
            Err(recover::RecoverError::NothingReadable { .. }) => {
                // Refused only when the damage left nothing at all, and
                // then nothing is written.
                let mut n = 0u64;
                let s = scan(&bytes, "damaged", &mut |_| n += 1);
                if let Ok(s) = s {
                    prop_assert!(n == 0 && s.trials.is_empty() && s.session.is_none());
                }
                prop_assert!(!output.exists());
                return Ok(());
            }
            Err(e) => panic!("{e}"),
        };
        let mut n = 0u64;
        let back = scan(&std::fs::read(&output).unwrap(), "recovered", &mut |_| n += 1).unwrap();
        prop_assert!(back.complete && back.problems.is_empty(), "{:?}", back.problems);
        // Our channels' messages (Foxglove's scene beside them is drawn
        // again from them).
        let ours: u64 = back
            .channels
            .values()
            .filter(|c| !c.topic.contains("/foxglove/"))
            .map(|c| c.messages)
            .sum();
        prop_assert_eq!(ours, rep.messages);
    }
}
