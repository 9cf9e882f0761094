//! Property tests of the sans-IO codecs: Bottles survive the binary (and, where text can say
//! them, the text) round trip; arbitrary bytes fed to every decoder never panic, and what a
//! decoder returns is never larger than its input; length fields above the limit are refused
//! from the header alone, before any payload arrives.

use proptest::prelude::*;
use yarp_proto::bottle::{Bottle, Value, Vocab};
use yarp_proto::carrier::{
    decode_connection_header, decode_header_reply, decode_index, decode_line, decode_message,
    decode_sender_name, decode_tcp_ack, decode_text_ack, decode_text_bottle, decode_text_message,
    encode_index, encode_message, yarp_number, Carrier, FrameError, Limits, Progress,
};
use yarp_proto::command::PortCommand;
use yarp_proto::image::Image;

fn vocab_word() -> impl Strategy<Value = Vocab> {
    "[a-z]{1,4}".prop_map(|s| Vocab::new(&s))
}

/// Any value the binary form can carry.
fn binary_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        any::<i8>().prop_map(Value::Int8),
        any::<i16>().prop_map(Value::Int16),
        any::<i32>().prop_map(Value::Int32),
        any::<i64>().prop_map(Value::Int64),
        any::<i32>().prop_map(|v| Value::Vocab(Vocab(v))),
        any::<f32>()
            .prop_filter("NaN != NaN", |f| !f.is_nan())
            .prop_map(Value::Float32),
        any::<f64>()
            .prop_filter("NaN != NaN", |f| !f.is_nan())
            .prop_map(Value::Float64),
        ".{0,12}".prop_map(Value::String),
        proptest::collection::vec(any::<u8>(), 0..16).prop_map(Value::Blob),
    ];
    leaf.prop_recursive(4, 48, 6, |inner| {
        proptest::collection::vec(inner, 0..6).prop_map(|v| Value::List(Bottle(v)))
    })
}

/// Values the text form can represent without changing type: int32, int64 outside the int32
/// range, float64, vocabs of letters, strings, blobs, lists.
fn text_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        any::<i32>().prop_map(Value::Int32),
        prop_oneof![i64::MIN..(i32::MIN as i64), (i32::MAX as i64 + 1)..i64::MAX]
            .prop_map(Value::Int64),
        any::<f64>()
            .prop_filter("NaN != NaN", |f| !f.is_nan())
            .prop_map(Value::Float64),
        vocab_word().prop_map(Value::Vocab),
        "[ -~\n\té]{0,12}".prop_map(Value::String),
        proptest::collection::vec(any::<u8>(), 0..8).prop_map(Value::Blob),
    ];
    leaf.prop_recursive(3, 32, 5, |inner| {
        proptest::collection::vec(inner, 0..5).prop_map(|v| Value::List(Bottle(v)))
    })
}

fn small_limits() -> Limits {
    Limits {
        max_message: 4096,
        ..Limits::default()
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn bottle_binary_round_trip(values in proptest::collection::vec(binary_value(), 0..8)) {
        let b = Bottle(values);
        let bytes = b.to_bytes();
        prop_assert_eq!(bytes.len(), b.encoded_len());
        prop_assert_eq!(Bottle::decode(&bytes).unwrap(), b.clone());
        // Every strict prefix is a truncation, never a wrong value.
        for cut in [0, bytes.len() / 2, bytes.len().saturating_sub(1)] {
            if cut < bytes.len() {
                let e = Bottle::decode_prefix(&bytes[..cut]).unwrap_err();
                prop_assert!(e.is_truncated(), "cut {} gave {:?}", cut, e);
            }
        }
    }

    #[test]
    fn bottle_text_round_trip(values in proptest::collection::vec(text_value(), 0..8)) {
        let b = Bottle(values);
        let text = b.to_text();
        prop_assert_eq!(Bottle::parse_text(&text), b.clone(), "text was {:?}", text);
        // A text carrier sends it as one logical message: our reader must get the same back.
        let wire = format!("D\r\n{text}\r\n");
        let (m, used) = decode_text_message(wire.as_bytes(), Limits::default())
            .unwrap()
            .done()
            .unwrap();
        prop_assert_eq!(used, wire.len());
        prop_assert_eq!(Bottle::parse_text(&m.body.unwrap()), b);
    }

    #[test]
    fn port_command_round_trip(
        reply in any::<bool>(),
        env in proptest::option::of("[ -~]{1,40}"),
    ) {
        let c = PortCommand::data_with(reply, env);
        let bin = c.to_binary();
        prop_assert_eq!(bin.len(), c.binary_len());
        prop_assert_eq!(PortCommand::decode_binary(&bin).unwrap(), (c.clone(), bin.len()));
        let line = c.to_text_line();
        prop_assert_eq!(PortCommand::from_text_line(line.trim_end_matches("\r\n")).unwrap(), c);
    }

    #[test]
    fn message_round_trip(blocks in proptest::collection::vec(
        proptest::collection::vec(any::<u8>(), 1..64), 1..6)) {
        let refs: Vec<&[u8]> = blocks.iter().map(|b| b.as_slice()).collect();
        let wire = encode_message(&refs);
        let (range, used) = decode_message(&wire, Limits::default()).unwrap().done().unwrap();
        prop_assert_eq!(used, wire.len());
        prop_assert_eq!(wire[range].to_vec(), blocks.concat());
        for cut in 0..wire.len() {
            let p = decode_message(&wire[..cut], Limits::default()).unwrap();
            prop_assert!(matches!(p, Progress::Need(n) if n >= 1 && cut + n <= wire.len()));
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let n = bytes.len();
        let lim = small_limits();
        if let Ok((b, used)) = Bottle::decode_prefix(&bytes) {
            prop_assert!(used <= n && b.encoded_len() <= n);
        }
        let _ = Bottle::decode(&bytes);
        if let Ok((_, used)) = PortCommand::decode_binary(&bytes) {
            prop_assert!(used <= n);
        }
        if let Ok(Progress::Done(i, used)) = decode_index(&bytes, lim) {
            prop_assert!(used <= n && i.total() <= lim.max_message);
        }
        if let Ok(Progress::Done(r, used)) = decode_message(&bytes, lim) {
            prop_assert!(r.end <= used && used <= n);
        }
        if let Ok((img, used)) = Image::decode_prefix(&bytes) {
            prop_assert!(used <= n && img.data.len() <= n);
        }
        if let Ok(Progress::Done(l, used)) = decode_line(&bytes, 128) {
            prop_assert!(used <= n && l.len() <= used);
        }
        if let Ok(Progress::Done(t, used)) = decode_text_bottle(&bytes, lim) {
            prop_assert!(used <= n && t.len() <= used);
        }
        if let Ok(Progress::Done(m, used)) = decode_text_message(&bytes, lim) {
            prop_assert!(used <= n && m.body.map_or(0, |b| b.len()) <= used);
        }
        if let Ok(Progress::Done(_, used)) = decode_connection_header(&bytes) {
            prop_assert!(used <= n);
        }
        if let Progress::Done(s, used) = decode_sender_name(&bytes) {
            prop_assert!(used <= n && s.len() <= used);
        }
        let _ = decode_tcp_ack(&bytes, lim);
        let _ = decode_text_ack(&bytes);
        for c in Carrier::SUPPORTED {
            let _ = decode_header_reply(c, &bytes);
        }
    }

    #[test]
    fn bytes_after_a_valid_prefix_never_panic(
        carrier in proptest::sample::select(Carrier::SUPPORTED.to_vec()),
        tail in proptest::collection::vec(any::<u8>(), 0..200),
    ) {
        // A valid connection header, then garbage: the decoders reject or wait, never panic.
        let mut wire = yarp_proto::carrier::encode_connection_header(carrier, "/fuzz").unwrap();
        let head = wire.len();
        wire.extend_from_slice(&tail);
        let (_, used) = decode_connection_header(&wire).unwrap().done().unwrap();
        prop_assert_eq!(used, head);
        let rest = &wire[head..];
        if carrier.is_text() {
            let _ = decode_text_message(rest, small_limits());
        } else if let Ok(Progress::Done(r, _)) = decode_message(rest, small_limits()) {
            let _ = PortCommand::decode_binary(&rest[r.clone()]);
            let _ = Bottle::decode_prefix(&rest[r]);
        }
    }

    #[test]
    fn oversize_lengths_refused_from_the_header(
        extra in 1u32..(i32::MAX as u32 - 4096),
        blocks in 1usize..4,
    ) {
        // An index announcing more than the limit is refused with only the index present.
        let lim = small_limits();
        let mut lens = vec![0usize; blocks];
        lens[0] = lim.max_message + extra as usize;
        let mut wire = Vec::new();
        encode_index(&lens, &mut wire);
        let too_large = |r: Result<(), FrameError>| matches!(r, Err(FrameError::TooLarge { .. }));
        prop_assert!(too_large(decode_index(&wire, lim).map(|_| ())));
        prop_assert!(too_large(decode_message(&wire, lim).map(|_| ())));
        // An ack claiming padding above the limit, likewise.
        let ack = yarp_number((lim.max_message + extra as usize).min(i32::MAX as usize) as i32);
        prop_assert!(too_large(decode_tcp_ack(&ack, lim).map(|_| ())));
        // A sender-name length is clamped to 1000 whatever it says.
        let mut name = (extra as i32).to_le_bytes().to_vec();
        name.extend_from_slice(b"/a\0");
        match decode_sender_name(&name) {
            Progress::Need(k) => prop_assert!(name.len() + k <= 1004),
            Progress::Done(_, used) => prop_assert!(used <= 1004),
        }
        // A text line longer than the limit fails once the limit is passed.
        let long = vec![b'x'; 200];
        prop_assert!(decode_line(&long, 100).is_err());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The udp reassembler loses nothing it need not: whatever datagrams are lost, exactly the
    /// messages whose every datagram arrived come out, in order and unchanged; each message
    /// that arrived in part is counted as dropped at most once.
    #[test]
    fn udp_reassembly_keeps_exactly_the_whole_messages(
        lens in proptest::collection::vec(1usize..5000, 1..12),
        size in 9usize..3000,
        keep in proptest::collection::vec(proptest::bool::weighted(0.85), 0..400),
    ) {
        use yarp_proto::datagram::{encode_datagrams, Reassembler};
        let mut r = Reassembler::new(Limits::default());
        let (mut expected, mut got, mut partial) = (Vec::new(), Vec::new(), 0u64);
        let mut mask = keep.iter().copied().chain(std::iter::repeat(true));
        for (i, len) in lens.iter().enumerate() {
            let body: Vec<u8> = (0..*len).map(|j| (i * 7 + j) as u8).collect();
            let msg = encode_message(&[b"\x02\0\0\0\x7e\0\0\x01d\0", &body]);
            let mut out = Vec::new();
            let ranges = encode_datagrams(&[&msg], size, &mut out);
            let kept: Vec<bool> = ranges.iter().map(|_| mask.next().unwrap()).collect();
            if kept.iter().all(|&k| k) {
                expected.push(msg.clone());
            } else if kept.iter().any(|&k| k) {
                partial += 1;
            }
            for (range, k) in ranges.into_iter().zip(kept) {
                if k {
                    got.extend(r.push(&out[range]).message.map(|m| m.bytes));
                }
            }
        }
        prop_assert_eq!(got, expected);
        prop_assert!(r.stats().dropped <= partial);
    }
}
