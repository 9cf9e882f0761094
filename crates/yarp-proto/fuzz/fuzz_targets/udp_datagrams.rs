//! The udp carrier's datagrams: a sequence of datagrams (each a 2-byte length, then its bytes)
//! fed to the reassembler. Never panics; every message it gives back is a whole message within
//! the limit, whose index says exactly its length; each message is counted once, as delivered
//! or dropped; cutting those messages again and feeding them to a fresh reassembler gives them
//! back unchanged.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::bottle::BottleLimits;
use yarp_proto::carrier::{decode_message, Limits, Progress};
use yarp_proto::datagram::{encode_datagrams, Reassembler};

fuzz_target!(|data: &[u8]| {
    let limits = Limits {
        max_message: 1 << 16,
        bottle: BottleLimits::default(),
    };
    let mut r = Reassembler::new(limits);
    let mut rest = data;
    let mut messages = Vec::new();
    let mut dropped = 0;
    while rest.len() >= 2 {
        let len = (usize::from(rest[0]) | usize::from(rest[1]) << 8).min(rest.len() - 2);
        let (datagram, after) = rest[2..].split_at(len);
        rest = after;
        let pushed = r.push(datagram);
        dropped += u64::from(pushed.dropped.is_some());
        if let Some(m) = pushed.message {
            assert!(m.bytes.len() <= limits.max_message + 18 + 4 * 510);
            let Ok(Progress::Done(range, used)) = decode_message(&m.bytes, limits) else {
                panic!("a reassembled message decodes");
            };
            assert_eq!((range, used), (m.payload.clone(), m.bytes.len()));
            messages.push(m.bytes);
        }
    }
    let stats = r.stats();
    assert_eq!(stats.messages, messages.len() as u64);
    assert_eq!(stats.dropped, dropped);
    assert_eq!(stats.dropped, stats.crc_errors + stats.gaps + stats.malformed);
    // What came through survives a round trip at any datagram size.
    let size = 9 + usize::from(data.first().copied().unwrap_or(0)) * 97;
    let mut again = Reassembler::new(limits);
    for m in &messages {
        let mut out = Vec::new();
        let ranges = encode_datagrams(&[m], size, &mut out);
        let mut got = None;
        for range in ranges {
            let pushed = again.push(&out[range]);
            assert_eq!(pushed.dropped, None);
            got = got.or(pushed.message);
        }
        assert_eq!(got.map(|g| g.bytes).as_ref(), Some(m));
    }
});
