//! The datagram framing of the udp carrier (`docs/yarp-protocol.md` §2.11), as YARP 3.5's
//! `DgramTwoWayStream` writes and reads it.
//!
//! A message is the same byte stream as on tcp (index, port command, body), cut into datagrams
//! of at most [`MAX_DATAGRAM`] bytes. Each datagram starts with 8 bytes: the CRC-32 of the rest
//! of the datagram and the datagram's number within its message (0, 1, 2, …), both int32
//! little-endian. The writer flushes at the end of every message, so a message always starts a
//! datagram; number −1 marks YARP's wake-up datagrams, which carry no data.
//!
//! [`encode_datagrams`] cuts a message; [`Reassembler`] puts messages back together, strictly:
//! a CRC error, a missing or repeated number, or a message whose bytes disagree with its index
//! drops that whole message, counted in [`ReassemblyStats`]. Memory follows the bytes that
//! arrive and the index is checked against [`Limits::max_message`] before anything is reserved.

use crate::carrier::{decode_index, FrameError, Limits, Progress};
use std::ops::Range;

/// Bytes before a datagram's data: CRC-32 and datagram number, int32 LE each.
pub const DATAGRAM_HEADER_LEN: usize = 8;

/// Largest datagram YARP 3.5 writes, header included (`UDP_MAX_DATAGRAM_SIZE`, 65507 − 8):
/// 65,491 bytes of message per datagram.
pub const MAX_DATAGRAM: usize = 65_499;

/// The datagram number of YARP's wake-up datagrams (sent to unblock its own reader on close):
/// never part of a message.
pub const WAKE_UP_NUMBER: i32 = -1;

/// The CRC-32 table (PNG/zlib polynomial 0xEDB88320, as YARP's `NetType::getCrc`).
const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut n = 0;
    while n < 256 {
        let mut c = n as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        table[n] = c;
        n += 1;
    }
    table
};

/// CRC-32 of `data` as YARP computes a datagram's (initial and final value all ones: zlib's).
pub fn crc32(data: &[u8]) -> u32 {
    !data.iter().fold(!0u32, |c, &b| {
        CRC_TABLE[((c ^ u32::from(b)) & 0xFF) as usize] ^ (c >> 8)
    })
}

/// The 8-byte header of a datagram carrying `data` as number `number` of its message.
pub fn datagram_header(number: i32, data: &[u8]) -> [u8; DATAGRAM_HEADER_LEN] {
    let mut h = [0u8; DATAGRAM_HEADER_LEN];
    h[..4].copy_from_slice(&crc32(data).to_le_bytes());
    h[4..].copy_from_slice(&number.to_le_bytes());
    h
}

/// Cuts one message (its parts concatenated: index, command, body) into datagrams of at most
/// `max_datagram` bytes (clamped to 9…[`MAX_DATAGRAM`]), as YARP's writer does: every datagram
/// full but the last. They are appended back to back to `out`; the returned ranges say where
/// each one is. A message of no bytes gives no datagram.
pub fn encode_datagrams(
    parts: &[&[u8]],
    max_datagram: usize,
    out: &mut Vec<u8>,
) -> Vec<Range<usize>> {
    let room = max_datagram.clamp(DATAGRAM_HEADER_LEN + 1, MAX_DATAGRAM) - DATAGRAM_HEADER_LEN;
    let total: usize = parts.iter().map(|p| p.len()).sum();
    let count = total.div_ceil(room);
    out.reserve(total + count * DATAGRAM_HEADER_LEN);
    let mut ranges = Vec::with_capacity(count);
    let mut bytes = parts.iter().flat_map(|p| p.chunks(room)).peekable();
    // Parts are cut into room-sized pieces, then pieces are packed into datagrams, so a
    // datagram may hold the end of one part and the start of the next.
    let mut pending: &[u8] = &[];
    for number in 0..count {
        let start = out.len();
        out.extend_from_slice(&[0; DATAGRAM_HEADER_LEN]);
        let mut left = room;
        while left > 0 {
            if pending.is_empty() {
                match bytes.next() {
                    Some(p) => pending = p,
                    None => break,
                }
            }
            let take = pending.len().min(left);
            out.extend_from_slice(&pending[..take]);
            pending = &pending[take..];
            left -= take;
        }
        let header = datagram_header(number as i32, &out[start + DATAGRAM_HEADER_LEN..]);
        out[start..start + DATAGRAM_HEADER_LEN].copy_from_slice(&header);
        ranges.push(start..out.len());
    }
    ranges
}

/// Why a message was dropped.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DropReason {
    /// A datagram's CRC does not match its bytes (corrupted, or cut short by a small buffer).
    #[error("a datagram failed its CRC check")]
    Crc,
    /// Datagram numbers skipped or went back: a datagram was lost (or reordered).
    #[error("datagram {got} arrived where {expected} was due (a datagram was lost)")]
    Gap {
        /// The number due next.
        expected: i32,
        /// The number that arrived.
        got: i32,
    },
    /// Fewer than 8 bytes: no header.
    #[error("a datagram of {0} bytes has no header")]
    Runt(usize),
    /// The bytes are not a YARP message (bad index, too large, more bytes than announced).
    #[error("not a YARP message: {0}")]
    Malformed(FrameError),
}

impl DropReason {
    /// A short name of the reason, for counting and rate-limited warnings.
    pub fn kind(&self) -> &'static str {
        match self {
            DropReason::Crc => "crc",
            DropReason::Gap { .. } => "gap",
            DropReason::Runt(_) => "runt",
            DropReason::Malformed(_) => "malformed",
        }
    }
}

/// What a [`Reassembler`] has seen since it was made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReassemblyStats {
    /// Datagrams given to it.
    pub datagrams: u64,
    /// Whole messages put together.
    pub messages: u64,
    /// Messages dropped, whatever the reason (each counted once).
    pub dropped: u64,
    /// Of those: CRC errors.
    pub crc_errors: u64,
    /// Of those: gaps in the datagram numbers.
    pub gaps: u64,
    /// Of those: datagrams without a header, or bytes that are not a message.
    pub malformed: u64,
}

/// A message put back together: its bytes as on tcp (index first) and where the payload
/// (port command and body) is within them.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Reassembled {
    /// The whole message, index included.
    pub bytes: Vec<u8>,
    /// The payload's range in `bytes`.
    pub payload: Range<usize>,
}

/// What one datagram did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Pushed {
    /// A message this datagram ended, if any.
    pub message: Option<Reassembled>,
    /// A message this datagram showed to be lost, if any (the one being assembled, or the one
    /// this datagram belongs to).
    pub dropped: Option<DropReason>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Between messages: the next datagram must be number 0.
    Idle,
    /// Datagrams `0..next` of a message are in the buffer.
    Assembling { next: i32 },
    /// The message in flight is lost (already counted): its datagrams are skipped until the
    /// next number 0.
    Skipping,
}

/// Puts udp messages back together from their datagrams, strictly (see the module docs).
#[derive(Debug)]
pub struct Reassembler {
    limits: Limits,
    state: State,
    buf: Vec<u8>,
    /// Index length and payload total once the index is complete.
    framing: Option<(usize, usize)>,
    /// Length of the last whole message: what buffers may be reserved to ahead of arrivals.
    last_len: usize,
    stats: ReassemblyStats,
}

impl Reassembler {
    /// A reassembler that refuses messages above `limits.max_message`.
    pub fn new(limits: Limits) -> Reassembler {
        Reassembler {
            limits,
            state: State::Idle,
            buf: Vec::new(),
            framing: None,
            last_len: 0,
            stats: ReassemblyStats::default(),
        }
    }

    /// What it has seen so far.
    pub fn stats(&self) -> ReassemblyStats {
        self.stats
    }

    /// Whether a message is partly assembled.
    pub fn is_mid_message(&self) -> bool {
        matches!(self.state, State::Assembling { .. })
    }

    /// Takes one datagram as received (header included).
    pub fn push(&mut self, datagram: &[u8]) -> Pushed {
        self.stats.datagrams += 1;
        let mut out = Pushed::default();
        if datagram.len() < DATAGRAM_HEADER_LEN {
            out.dropped = self.lose(DropReason::Runt(datagram.len()));
            return out;
        }
        let (head, data) = datagram.split_at(DATAGRAM_HEADER_LEN);
        let crc = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
        let number = i32::from_le_bytes([head[4], head[5], head[6], head[7]]);
        if number == WAKE_UP_NUMBER {
            return out;
        }
        if crc32(data) != crc {
            out.dropped = self.lose(DropReason::Crc);
            return out;
        }
        match (self.state, number) {
            (State::Assembling { .. }, 0) => {
                // The message in flight never got its end: lost; this one starts afresh.
                let expected = self.expected();
                out.dropped = self.lose(DropReason::Gap { expected, got: 0 });
                self.start();
            }
            (_, 0) => self.start(),
            (State::Assembling { next }, n) if n == next => {}
            (State::Assembling { next }, got) => {
                out.dropped = self.lose(DropReason::Gap {
                    expected: next,
                    got,
                });
                return out;
            }
            (State::Idle, got) => {
                // The start of this message was lost.
                out.dropped = self.lose(DropReason::Gap { expected: 0, got });
                return out;
            }
            (State::Skipping, _) => return out,
        }
        match self.append(data) {
            Ok(done) => out.message = done,
            Err(e) => {
                let lost = self.lose(DropReason::Malformed(e));
                out.dropped = out.dropped.or(lost);
            }
        }
        out
    }

    /// The number due next, for a gap's report.
    fn expected(&self) -> i32 {
        match self.state {
            State::Assembling { next } => next,
            _ => 0,
        }
    }

    /// Begins a message with datagram 0.
    fn start(&mut self) {
        self.buf.clear();
        self.framing = None;
        self.state = State::Assembling { next: 0 };
    }

    /// Counts a lost message (once: a message already being skipped is not counted again) and
    /// skips the rest of it; `None` when it was already counted.
    fn lose(&mut self, reason: DropReason) -> Option<DropReason> {
        if self.state == State::Skipping {
            return None;
        }
        self.stats.dropped += 1;
        match reason {
            DropReason::Crc => self.stats.crc_errors += 1,
            DropReason::Gap { .. } => self.stats.gaps += 1,
            DropReason::Runt(_) | DropReason::Malformed(_) => self.stats.malformed += 1,
        }
        self.state = State::Skipping;
        self.buf.clear();
        self.framing = None;
        Some(reason)
    }

    /// Adds a datagram's data to the message in flight; the message once it is whole.
    fn append(&mut self, data: &[u8]) -> Result<Option<Reassembled>, FrameError> {
        let State::Assembling { next } = self.state else {
            unreachable!("append is only called while assembling");
        };
        if let Some((head, total)) = self.framing {
            if self.buf.len() + data.len() > head + total {
                return Err(more_than_announced(
                    self.buf.len() + data.len(),
                    head + total,
                ));
            }
        }
        self.buf.extend_from_slice(data);
        // Wrapping: a peer could send 2³¹ empty datagrams; the numbers then no longer match.
        self.state = State::Assembling {
            next: next.wrapping_add(1),
        };
        if self.framing.is_none() {
            match decode_index(&self.buf, self.limits)? {
                Progress::Done(index, head) => {
                    let total = index.total();
                    self.framing = Some((head, total));
                    // Room for the rest, bounded by what this peer really sent last time.
                    let rest = (head + total).saturating_sub(self.buf.len());
                    self.buf.reserve(rest.min(self.last_len.max(MAX_DATAGRAM)));
                }
                Progress::Need(_) => return Ok(None),
            }
        }
        let (head, total) = self.framing.expect("framing known");
        let end = head + total;
        if self.buf.len() > end {
            return Err(more_than_announced(self.buf.len(), end));
        }
        if self.buf.len() < end {
            return Ok(None);
        }
        self.state = State::Idle;
        self.framing = None;
        self.last_len = end;
        self.stats.messages += 1;
        Ok(Some(Reassembled {
            bytes: std::mem::take(&mut self.buf),
            payload: head..end,
        }))
    }
}

/// A message whose datagrams carry more bytes than its index announced.
fn more_than_announced(got: usize, announced: usize) -> FrameError {
    FrameError::TooLarge {
        what: "datagram data beyond the message's index",
        len: got as u64,
        max: announced,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::carrier::encode_message;

    fn cut(msg: &[u8], max: usize) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let ranges = encode_datagrams(&[msg], max, &mut out);
        ranges.into_iter().map(|r| out[r].to_vec()).collect()
    }

    fn message(len: usize, seed: u8) -> Vec<u8> {
        let body: Vec<u8> = (0..len)
            .map(|i| (i as u8).wrapping_mul(31) ^ seed)
            .collect();
        encode_message(&[b"\x02\0\0\0\x7e\0\0\x01d\0", &body])
    }

    #[test]
    fn crc_is_zlibs() {
        // The standard check value of CRC-32 (ISO-HDLC, as zlib and PNG).
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn datagrams_are_full_but_the_last_and_numbered() {
        let msg = message(200_000, 1);
        let d = cut(&msg, MAX_DATAGRAM);
        assert_eq!(d.len(), msg.len().div_ceil(MAX_DATAGRAM - 8));
        for (i, g) in d.iter().enumerate() {
            assert_eq!(i32::from_le_bytes(g[4..8].try_into().unwrap()), i as i32);
            assert_eq!(
                u32::from_le_bytes(g[..4].try_into().unwrap()),
                crc32(&g[8..])
            );
        }
        assert!(d[..d.len() - 1].iter().all(|g| g.len() == MAX_DATAGRAM));
        let joined: Vec<u8> = d.iter().flat_map(|g| g[8..].to_vec()).collect();
        assert_eq!(joined, msg);
    }

    #[test]
    fn parts_are_packed_across_datagram_boundaries() {
        let msg = message(1000, 2);
        let (a, b) = msg.split_at(37);
        let mut out = Vec::new();
        let split: Vec<Vec<u8>> = encode_datagrams(&[a, b], 108, &mut out)
            .into_iter()
            .map(|r| out[r].to_vec())
            .collect();
        assert_eq!(split, cut(&msg, 108));
        assert!(split.iter().all(|g| g.len() <= 108));
    }

    #[test]
    fn whole_messages_come_back_in_order() {
        let mut r = Reassembler::new(Limits::default());
        for seed in 0..3 {
            let msg = message(150_000 + seed as usize, seed);
            let d = cut(&msg, MAX_DATAGRAM);
            let (last, first) = d.split_last().unwrap();
            for g in first {
                assert_eq!(r.push(g), Pushed::default());
                assert!(r.is_mid_message());
            }
            let got = r
                .push(last)
                .message
                .expect("the last datagram ends the message");
            assert_eq!(got.bytes, msg);
            assert_eq!(
                &got.bytes[got.payload.clone()],
                &msg[msg.len() - (150_010 + seed as usize)..]
            );
        }
        let s = r.stats();
        assert_eq!((s.messages, s.dropped), (3, 0));
    }

    #[test]
    fn a_lost_datagram_drops_its_message_only() {
        let mut r = Reassembler::new(Limits::default());
        let (a, b, c) = (message(140_000, 1), message(140_000, 2), message(10, 3));
        let da = cut(&a, MAX_DATAGRAM);
        for g in [&da[0], &da[2]] {
            let _ = r.push(g);
        }
        // The rest of `a` was counted once; `b` comes through whole.
        let mut got = Vec::new();
        for g in cut(&b, MAX_DATAGRAM).iter().chain(&cut(&c, MAX_DATAGRAM)) {
            got.extend(r.push(g).message.map(|m| m.bytes));
        }
        assert_eq!(got, vec![b, c]);
        assert_eq!(r.stats().dropped, 1);
        assert_eq!(r.stats().gaps, 1);
    }

    #[test]
    fn a_lost_tail_is_counted_when_the_next_message_starts() {
        let mut r = Reassembler::new(Limits::default());
        let (a, b) = (message(140_000, 1), message(10, 2));
        let da = cut(&a, MAX_DATAGRAM);
        let _ = r.push(&da[0]);
        let _ = r.push(&da[1]);
        let p = r.push(&cut(&b, MAX_DATAGRAM)[0]);
        assert_eq!(
            p.dropped,
            Some(DropReason::Gap {
                expected: 2,
                got: 0
            })
        );
        assert_eq!(p.message.map(|m| m.bytes), Some(b));
    }

    #[test]
    fn a_corrupt_datagram_drops_its_message() {
        let mut r = Reassembler::new(Limits::default());
        let a = message(140_000, 1);
        let mut da = cut(&a, MAX_DATAGRAM);
        da[1][500] ^= 0x40;
        let reasons: Vec<_> = da.iter().filter_map(|g| r.push(g).dropped).collect();
        assert_eq!(reasons, vec![DropReason::Crc]);
        let s = r.stats();
        assert_eq!((s.messages, s.dropped, s.crc_errors), (0, 1, 1));
    }

    #[test]
    fn wake_up_datagrams_are_ignored() {
        let mut r = Reassembler::new(Limits::default());
        let mut wake = datagram_header(WAKE_UP_NUMBER, &[0; 10]).to_vec();
        wake.extend_from_slice(&[0; 10]);
        assert_eq!(r.push(&wake), Pushed::default());
        let m = message(5, 0);
        assert_eq!(r.push(&cut(&m, MAX_DATAGRAM)[0]).message.unwrap().bytes, m);
        assert_eq!(r.stats().dropped, 0);
    }

    #[test]
    fn limits_and_bad_bytes_are_refused_before_allocating() {
        let limits = Limits {
            max_message: 1000,
            ..Limits::default()
        };
        let mut r = Reassembler::new(limits);
        let big = message(2000, 0);
        let p = r.push(&cut(&big, MAX_DATAGRAM)[0]);
        assert!(matches!(
            p.dropped,
            Some(DropReason::Malformed(FrameError::TooLarge { .. }))
        ));
        // More bytes than the index says, a datagram with no header, a non-message.
        let mut long = message(10, 0);
        long.push(0);
        assert!(matches!(
            r.push(&cut(&long, MAX_DATAGRAM)[0]).dropped,
            Some(DropReason::Malformed(_))
        ));
        let ok = message(3, 0);
        assert!(r.push(&cut(&ok, MAX_DATAGRAM)[0]).message.is_some());
        assert_eq!(r.push(&[1, 2, 3]).dropped, Some(DropReason::Runt(3)));
        let junk = cut(b"not a yarp message at all", MAX_DATAGRAM);
        assert!(matches!(
            r.push(&junk[0]).dropped,
            Some(DropReason::Malformed(_))
        ));
        assert_eq!(r.stats().malformed, 4);
    }
}
