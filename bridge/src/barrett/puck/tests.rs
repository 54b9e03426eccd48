use super::*;
use crate::barrett::props::{tact, MOTOR_FW_145};
use proptest::prelude::*;

fn prop(name: &str) -> Property {
    MOTOR_FW_145.get(name).unwrap()
}

#[test]
fn identifiers_follow_the_documented_layout() {
    // Host to F1: (0 << 5) | 11.
    assert_eq!(get(F1, prop("P")).unwrap().id, 11);
    assert_eq!(get(F1, prop("P")).unwrap().bytes(), &[48]);
    // F1's position reply on group 3: 0x400 | (11 << 5) | 3 = 0x563.
    assert_eq!(position(F1, 0, 0).unwrap().id, 0x563);
    // Tactile replies on group 9, as the facts list them.
    let ids: Vec<u16> = [F1, F2, F3, SPREAD]
        .iter()
        .map(|&p| tactile_frames(p, &[0; CELLS]).unwrap()[0].id)
        .collect();
    assert_eq!(ids, [0x569, 0x589, 0x5A9, 0x5C9]);
    // The hand group from the host: 0x405.
    let s = set(
        Address::Group {
            from: HOST,
            group: HAND_GROUP,
        },
        prop("TACT"),
        tact::FULL,
    )
    .unwrap();
    assert_eq!(s.id, 0x405);
    assert_eq!(s.bytes(), &[0x80 | 106, 0, 2, 0, 0, 0]);
    assert_eq!(Address::of(0x563), Address::Group { from: 11, group: 3 });
    assert_eq!(Address::of(11), Address::Node { from: 0, to: 11 });
    assert!(Address::Node { from: 40, to: 1 }.id().is_err());
}

#[test]
fn sets_and_answers_round_trip_with_sign() {
    for v in [0, 1, -1, 195_000, -36_000, i32::MAX, i32::MIN] {
        let f = answer(F2, prop("SG"), v).unwrap();
        assert_eq!(f.id, 12 << 5, "to the host, node 0");
        assert_eq!(
            decode(&f).unwrap(),
            Message::Set {
                property: 25,
                value: v as i64
            }
        );
    }
    assert_eq!(
        decode(&get(F3, prop("JP")).unwrap()).unwrap(),
        Message::Get { property: 96 }
    );
}

#[test]
fn positions_pack_two_signed_22_bit_values() {
    assert_eq!(sign_extend_22(0x3F_FFFF), -1);
    assert_eq!(sign_extend_22(0x20_0000), -(1 << 21));
    assert_eq!(sign_extend_22(0x1F_FFFF), (1 << 21) - 1);
    // Bits above 22 are ignored.
    assert_eq!(sign_extend_22(0xFFC0_0001), 1);
    for (m, j) in [
        (0, 0),
        (195_000, 1_560),
        (-1, -2),
        ((1 << 21) - 1, -(1 << 21)),
    ] {
        let f = position(F1, m, j).unwrap();
        assert_eq!(f.len, 6);
        assert_eq!(
            decode(&f).unwrap(),
            Message::Position { motor: m, joint: j }
        );
    }
    // A documented layout: motor -1 is 3F FF FF.
    assert_eq!(
        &position(F1, -1, 5).unwrap().bytes()[..3],
        &[0x3F, 0xFF, 0xFF]
    );
}

#[test]
fn a_full_tactile_read_is_five_frames_of_12_bit_cells() {
    let cells: [u16; CELLS] = std::array::from_fn(|i| (i as u16 * 171) % 4096);
    let frames = tactile_frames(F3, &cells).unwrap();
    assert_eq!(frames.len(), 5);
    assert_eq!(
        frames.iter().map(|f| f.len).collect::<Vec<_>>(),
        [8, 8, 8, 8, 7]
    );
    // The sequence nibble leads each frame.
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f.data[0] >> 4, k as u8);
    }
    // First frame by hand: nibble 0, then 0x000, 0x0AB (171), 0x156 (342)...
    assert_eq!(&frames[0].bytes()[..3], &[0x00, 0x00, 0x0A]);
    // Reassembled in any order.
    let mut a = TactileAssembler::default();
    let mut out = None;
    for f in frames.iter().rev() {
        match decode(f).unwrap() {
            Message::Tactile { seq, cells } => out = a.push(seq, &cells),
            m => panic!("{m:?}"),
        }
    }
    assert_eq!(out, Some(cells));
    // Counts above 12 bits are clipped, not wrapped.
    let mut big = [0u16; CELLS];
    big[7] = 60_000;
    let f = tactile_frames(F1, &big).unwrap();
    let Message::Tactile { cells, .. } = decode(&f[1]).unwrap() else {
        panic!()
    };
    assert_eq!(cells[2], 4095);
}

#[test]
fn malformed_frames_are_named() {
    let f = |id: u16, b: &[u8]| Frame::new(id, b).unwrap();
    let e = decode(&f(0x563, &[1, 2, 3])).unwrap_err().to_string();
    assert!(e.contains("position reply of 3 bytes"), "{e}");
    let e = decode(&f(0x569, &[0x70, 0, 0, 0, 0, 0, 0, 0]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("tactile frame number 7"), "{e}");
    let e = decode(&f(0x569, &[0x40, 0, 0])).unwrap_err().to_string();
    assert!(e.contains("tactile frame 4 of 3 bytes"), "{e}");
    assert!(decode(&f(11, &[])).is_err());
    assert!(decode(&f(11, &[0x80])).is_err());
    assert!(Frame::new(0x800, &[]).is_err());
    assert!(Frame::new(1, &[0; 9]).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    /// Any identifier and bytes decode to a message or an error, never a
    /// panic.
    #[test]
    fn any_frame_decodes_or_errs(id in 0u16..0x800, bytes in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let f = Frame::new(id, &bytes).unwrap();
        if let Ok(Message::Tactile { seq, cells }) = decode(&f) {
            prop_assert!(seq < 5);
            prop_assert!(cells.len() == 4 || cells.len() == 5);
            let mut a = TactileAssembler::default();
            let _ = a.push(seq, &cells);
        }
    }

    /// Positions round-trip over the whole 22-bit range.
    #[test]
    fn positions_round_trip(m in -(1i32 << 21)..(1 << 21), j in -(1i32 << 21)..(1 << 21)) {
        prop_assert_eq!(decode(&position(F2, m, j).unwrap()).unwrap(), Message::Position { motor: m, joint: j });
    }

    /// Tactile reads round-trip for any 12-bit cells.
    #[test]
    fn tactile_round_trips(cells in proptest::array::uniform24(0u16..4096)) {
        let mut a = TactileAssembler::default();
        let mut out = None;
        for f in tactile_frames(F1, &cells).unwrap() {
            if let Message::Tactile { seq, cells } = decode(&f).unwrap() {
                out = a.push(seq, &cells);
            }
        }
        prop_assert_eq!(out, Some(cells));
    }
}
