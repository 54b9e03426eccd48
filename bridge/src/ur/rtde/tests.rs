use super::*;
use proptest::prelude::*;

fn round_trip_request(r: Request) {
    let bytes = r.package().encode().unwrap();
    let mut f = Framer::default();
    f.push(&bytes);
    let p = f.next_package().unwrap().unwrap();
    assert_eq!(Request::decode(&p).unwrap(), r);
    assert_eq!(f.next_package().unwrap(), None);
}

fn round_trip_reply(r: Reply) {
    let bytes = r.package().encode().unwrap();
    let mut f = Framer::default();
    f.push(&bytes);
    let p = f.next_package().unwrap().unwrap();
    assert_eq!(Reply::decode(&p).unwrap(), r);
}

#[test]
fn packages_have_the_documented_layout() {
    // Size 5 (header included), 'V', version 2 big-endian.
    assert_eq!(
        Request::ProtocolVersion(2).package().encode().unwrap(),
        [0, 5, b'V', 0, 2]
    );
    let setup = Request::SetupOutputs {
        frequency: 500.0,
        names: vec!["timestamp".into(), "actual_q".into()],
    }
    .package()
    .encode()
    .unwrap();
    assert_eq!(&setup[..3], &[0, 3 + 8 + 18, b'O']);
    assert_eq!(&setup[3..11], &500f64.to_be_bytes());
    assert_eq!(&setup[11..], b"timestamp,actual_q");
    let version = Reply::ControllerVersion {
        major: 5,
        minor: 11,
        bugfix: 0,
        build: 7,
    }
    .package()
    .encode()
    .unwrap();
    assert_eq!(
        version,
        [0, 19, b'v', 0, 0, 0, 5, 0, 0, 0, 11, 0, 0, 0, 0, 0, 0, 0, 7]
    );
}

#[test]
fn every_package_round_trips() {
    for r in [
        Request::ProtocolVersion(2),
        Request::ControllerVersion,
        Request::SetupOutputs {
            frequency: 125.0,
            names: vec!["actual_q".into(), "actual_TCP_pose".into()],
        },
        Request::SetupInputs {
            names: vec!["input_double_register_24".into()],
        },
        Request::Start,
        Request::Pause,
        Request::Data {
            recipe: 2,
            payload: vec![1, 2, 3],
        },
    ] {
        round_trip_request(r);
    }
    for r in [
        Reply::ProtocolVersion { accepted: true },
        Reply::ProtocolVersion { accepted: false },
        Reply::ControllerVersion {
            major: 5,
            minor: 12,
            bugfix: 1,
            build: 1_234_567,
        },
        Reply::SetupOutputs {
            recipe: 1,
            types: vec!["DOUBLE".into(), NOT_FOUND.into()],
        },
        Reply::SetupInputs {
            recipe: 0,
            types: vec![IN_USE.into()],
        },
        Reply::Start { accepted: true },
        Reply::Pause { accepted: false },
        Reply::Text {
            message: "hello".into(),
            source: "handful".into(),
            level: 2,
        },
        Reply::Data {
            recipe: 1,
            payload: 7f64.to_be_bytes().to_vec(),
        },
    ] {
        round_trip_reply(r);
    }
}

#[test]
fn a_trailing_comma_adds_no_variable() {
    let mut p = 125f64.to_be_bytes().to_vec();
    p.extend(b"timestamp,actual_q,");
    let r = Request::decode(&Package {
        kind: kind::SETUP_OUTPUTS,
        payload: p,
    })
    .unwrap();
    assert_eq!(
        r,
        Request::SetupOutputs {
            frequency: 125.0,
            names: vec!["timestamp".into(), "actual_q".into()]
        }
    );
}

#[test]
fn fields_decode_in_recipe_order() {
    let values = [
        Value::Double(12.5),
        Value::Vector6d([1.0, -2.0, 3.0, 0.5, 0.25, -0.125]),
        Value::Int32(-7),
        Value::Uint32(9),
        Value::Bool(true),
        Value::Uint8(200),
        Value::Uint64(1 << 40),
        Value::Vector3d([0.1, 0.2, 0.3]),
        Value::Vector6Int32([1, -1, 2, -2, 3, -3]),
        Value::Vector6Uint32([1, 2, 3, 4, 5, 6]),
    ];
    let mut b = Vec::new();
    values.iter().for_each(|v| v.write(&mut b));
    let types: Vec<FieldType> = values.iter().map(Value::field_type).collect();
    assert_eq!(decode_fields(&types, &b).unwrap(), values);
    // One byte short or long: refused, not misread.
    assert!(decode_fields(&types, &b[..b.len() - 1]).is_err());
    b.push(0);
    assert!(matches!(
        decode_fields(&types, &b),
        Err(CodecError::Length { .. })
    ));
    for t in FieldType::ALL {
        assert_eq!(FieldType::parse(t.name()).unwrap(), t);
    }
    assert!(FieldType::parse("STRING").is_err());
}

#[test]
fn bad_packages_are_named() {
    let mut f = Framer::default();
    f.push(&[0, 2, b'V']);
    assert_eq!(f.next_package(), Err(CodecError::TooShort(2)));
    let p = |kind: u8, payload: &[u8]| Package {
        kind,
        payload: payload.to_vec(),
    };
    assert!(matches!(
        Reply::decode(&p(b'V', &[])),
        Err(CodecError::Length { .. })
    ));
    assert!(matches!(
        Reply::decode(&p(b'X', &[])),
        Err(CodecError::UnexpectedType(b'X', 'X'))
    ));
    let mut bad_freq = f64::NAN.to_be_bytes().to_vec();
    bad_freq.extend(b"actual_q");
    assert!(matches!(
        Request::decode(&p(b'O', &bad_freq)),
        Err(CodecError::Frequency(_))
    ));
    // A text whose lengths run past the payload.
    assert!(Reply::decode(&p(b'M', &[10, b'a'])).is_err());
    assert!(Reply::decode(&p(b'O', &[1, 0xff, 0xfe])).is_err());
    assert!(Package {
        kind: b'U',
        payload: vec![0; 70_000]
    }
    .encode()
    .is_err());
}

#[test]
fn a_stream_cut_anywhere_frames_the_same_packages() {
    let packages = [
        Reply::ProtocolVersion { accepted: true }.package(),
        Reply::Data {
            recipe: 1,
            payload: vec![9; 100],
        }
        .package(),
        Reply::Start { accepted: true }.package(),
    ];
    let bytes: Vec<u8> = packages.iter().flat_map(|p| p.encode().unwrap()).collect();
    for cut in 0..bytes.len() {
        let mut f = Framer::default();
        let mut got = Vec::new();
        f.push(&bytes[..cut]);
        while let Some(p) = f.next_package().unwrap() {
            got.push(p);
        }
        f.push(&bytes[cut..]);
        while let Some(p) = f.next_package().unwrap() {
            got.push(p);
        }
        assert_eq!(got, packages, "cut at {cut}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Any bytes: framing and decoding either side give a value or an
    /// error, never a panic.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let mut f = Framer::default();
        f.push(&bytes);
        while let Ok(Some(p)) = f.next_package() {
            let _ = Request::decode(&p);
            if let Ok(Reply::Data { payload, .. }) = Reply::decode(&p) {
                let _ = decode_fields(&[FieldType::Double, FieldType::Vector6d], &payload);
            }
        }
    }

    /// Any package type with any payload decodes or errs, never panics.
    #[test]
    fn arbitrary_payloads_never_panic(kind in any::<u8>(), payload in proptest::collection::vec(any::<u8>(), 0..200)) {
        let p = Package { kind, payload };
        let _ = Request::decode(&p);
        let _ = Reply::decode(&p);
    }

    /// Output setups round-trip for any frequency and names.
    #[test]
    fn setups_round_trip(frequency in 0.001f64..10_000.0, names in proptest::collection::vec("[a-z_]{1,20}", 1..12)) {
        let r = Request::SetupOutputs { frequency, names };
        let p = Package { kind: kind::SETUP_OUTPUTS, payload: r.package().payload };
        prop_assert_eq!(Request::decode(&p).unwrap(), r);
    }
}
