//! Finding a name server by multicast, as `yarp detect` does (YARP 3.5's `FallbackNameClient`
//! and `FallbackNameServer`, `docs/yarp-protocol.md` §1.6).
//!
//! The client joins [`DISCOVERY_GROUP`] and sends one datagram to it: `NAME_SERVER query
//! NAMESPACE` and a newline, framed as a udp datagram (CRC-32 and index 0,
//! [`crate::datagram`]). A server listening on the group answers on the group with its
//! registration line, framed the same way; the client takes the first line that starts with
//! `registration `. Both datagrams were captured from real YARP 3.5 (`proto/vectors/discovery.txt`).

use crate::datagram::{crc32, datagram_header, DATAGRAM_HEADER_LEN};
use crate::names::{Registration, DEFAULT_PORT, NAME_SERVER_WORD};
use std::net::Ipv4Addr;

/// The group and port discovery queries go to: YARP's `fallback` contact.
/// ([`crate::names::FALLBACK_GROUP`] spelled as numbers; the tests check they agree.)
pub const DISCOVERY_GROUP: (Ipv4Addr, u16) = (Ipv4Addr::new(224, 2, 1, 1), DEFAULT_PORT);

/// Longest query or reply line accepted.
pub const MAX_LINE: usize = 4096;

/// The datagram a client sends to find the server of `namespace`.
pub fn encode_query(namespace: &str) -> Vec<u8> {
    frame(format!("{NAME_SERVER_WORD} query {namespace}\n").as_bytes())
}

/// The datagram a server answers with: its registration line.
pub fn encode_reply(own: &Registration) -> Vec<u8> {
    frame(format!("{}\n", own.to_line()).as_bytes())
}

fn frame(line: &[u8]) -> Vec<u8> {
    let mut out = datagram_header(0, line).to_vec();
    out.extend_from_slice(line);
    out
}

/// The line a datagram of the discovery group carries: `None` for what is no such datagram
/// (a bad CRC, another index: the writer's wake-ups, another message's pieces, a long line).
fn line(datagram: &[u8]) -> Option<&str> {
    let (head, body) = (
        datagram.get(..DATAGRAM_HEADER_LEN)?,
        &datagram[DATAGRAM_HEADER_LEN..],
    );
    let crc = u32::from_le_bytes(head[..4].try_into().ok()?);
    let index = i32::from_le_bytes(head[4..].try_into().ok()?);
    if index != 0 || body.len() > MAX_LINE || crc != crc32(body) {
        return None;
    }
    let text = std::str::from_utf8(body).ok()?;
    Some(
        text.strip_suffix('\n')
            .unwrap_or(text)
            .trim_end_matches('\r'),
    )
}

/// The namespace a query datagram asks for, or `None` when it is no query.
pub fn decode_query(datagram: &[u8]) -> Option<String> {
    let mut words = line(datagram)?.split_whitespace();
    match (words.next(), words.next(), words.next(), words.next()) {
        (Some(w), Some("query"), Some(ns), None) if w == NAME_SERVER_WORD => Some(ns.to_string()),
        _ => None,
    }
}

/// The registration a reply datagram carries, or `None` when it is no reply (a query, which
/// every member of the group sees too, or anything else).
pub fn decode_reply(datagram: &[u8]) -> Option<Registration> {
    let line = line(datagram)?;
    if !line.starts_with("registration ") {
        return None;
    }
    Registration::parse_line(line).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::names::FALLBACK_GROUP;

    #[test]
    fn the_group_is_yarps_fallback_contact() {
        assert_eq!(
            DISCOVERY_GROUP,
            (FALLBACK_GROUP.parse::<Ipv4Addr>().unwrap(), 10000)
        );
    }

    /// The datagrams real YARP 3.5 sent, by kind.
    fn captured() -> Vec<(String, Vec<u8>)> {
        include_str!("../../../proto/vectors/discovery.txt")
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
            .map(|l| {
                let w: Vec<&str> = l.split_whitespace().collect();
                let hex = w[2];
                let bytes = (0..hex.len())
                    .step_by(2)
                    .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
                    .collect();
                (w[0].to_string(), bytes)
            })
            .collect()
    }

    #[test]
    fn real_yarps_datagrams_are_what_we_send_and_read() {
        let got = captured();
        assert_eq!(got.len(), 3);
        let (query, reply, wakeup) = (&got[0].1, &got[1].1, &got[2].1);
        assert_eq!(&encode_query("/root"), query, "yarp detect's query");
        assert_eq!(decode_query(query).as_deref(), Some("/root"));
        let own = Registration {
            name: "/root".into(),
            host: "127.0.0.1".into(),
            port: 10123,
            carrier: "tcp".into(),
        };
        assert_eq!(decode_reply(reply), Some(own.clone()));
        assert_eq!(&encode_reply(&own), reply, "yarpserver's answer");
        assert_eq!((decode_query(wakeup), decode_reply(wakeup)), (None, None));
    }

    #[test]
    fn queries_and_replies_round_trip_and_others_are_not_taken() {
        let q = encode_query("/lab");
        assert_eq!(decode_query(&q).as_deref(), Some("/lab"));
        assert_eq!(decode_reply(&q), None, "a query is no reply");
        let own = Registration {
            name: "/lab".into(),
            host: "10.0.0.2".into(),
            port: 10000,
            carrier: "tcp".into(),
        };
        let r = encode_reply(&own);
        assert_eq!(decode_reply(&r), Some(own));
        assert_eq!(decode_query(&r), None);
        let mut bad = q.clone();
        *bad.last_mut().unwrap() ^= 1;
        assert_eq!(decode_query(&bad), None, "a CRC error");
        assert_eq!(decode_query(&q[..5]), None, "a runt");
    }
}
