//! The client's side of the dialogue: reply bytes split into lines (`ReplyLines`, however they
//! arrive), classic replies, tcp replies and registration lines. Never panics; splitting is
//! the same whole or in pieces; a registration line round-trips.
#![no_main]
use libfuzzer_sys::fuzz_target;
use yarp_proto::names::{classic_reply, tcp_reply_lines, Registration, ReplyLines};

fn lines_of(chunks: &[&[u8]]) -> Vec<String> {
    let mut r = ReplyLines::default();
    let mut out = Vec::new();
    for c in chunks {
        r.push(c);
        while let Some(l) = r.next_line() {
            out.push(l);
        }
    }
    out.extend(r.finish());
    out
}

fuzz_target!(|data: &[u8]| {
    let cut = data
        .first()
        .map(|&b| b as usize % (data.len() + 1))
        .unwrap_or(0);
    let whole = lines_of(&[data]);
    assert_eq!(whole, lines_of(&[&data[..cut], &data[cut..]]));
    let _ = classic_reply(&mut whole.clone().into_iter());
    let _ = tcp_reply_lines(data);
    for l in &whole {
        if let Ok(r) = Registration::parse_line(l) {
            assert_eq!(Registration::parse_line(&r.to_line()).ok(), Some(r));
        }
    }
});
