//! `Stamp`, YARP's envelope (`docs/yarp-protocol.md` §5): a sequence count and a time in seconds,
//! carried as text after the data command (`D 7 1600000000.123456`).

use super::floattext::{float_prefix_len, format_g};
use std::fmt;

/// A YARP envelope: sequence number and acquisition time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stamp {
    /// Sequence count (YARP wraps it to 0 after `i32::MAX`).
    pub count: i32,
    /// Time in seconds, usually since the Unix epoch.
    pub time: f64,
}

impl Stamp {
    /// YARP's invalid Stamp: count −1, time 0.
    pub const INVALID: Stamp = Stamp {
        count: -1,
        time: 0.0,
    };

    /// A Stamp with the given count and time.
    pub fn new(count: i32, time: f64) -> Stamp {
        Stamp { count, time }
    }

    /// Whether this is a real envelope (YARP: count ≥ 0).
    pub fn is_valid(&self) -> bool {
        self.count >= 0
    }

    /// The next Stamp in a sequence, as `Stamp::update(time)`: count + 1 (wrapping to 0).
    pub fn next(&self, time: f64) -> Stamp {
        let count = if self.count == i32::MAX || self.count < 0 {
            0
        } else {
            self.count + 1
        };
        Stamp { count, time }
    }

    /// The envelope text we send: enough digits (17 significant) that the float64 time comes
    /// back bit for bit, which real YARP's `%lg` reader accepts.
    pub fn to_envelope(&self) -> String {
        format!("{} {}", self.count, format_g(self.time, 17))
    }

    /// The envelope text exactly as YARP 3.5 writes it (`%d %.15g`), for byte-exact comparisons.
    pub fn to_yarp_envelope(&self) -> String {
        format!("{} {}", self.count, format_g(self.time, 15))
    }

    /// Parses an envelope as YARP's Stamp reader does (`sscanf("%d %lg")`): `None` when fewer
    /// than two fields parse, which YARP reports as an invalid Stamp.
    pub fn parse(envelope: &str) -> Option<Stamp> {
        let s = envelope.trim_start();
        let (count, used) = scan_int(s)?;
        // As in sscanf, the float starts right after the integer (whitespace optional), so a
        // one-float envelope "1634567890.123" reads as count 1634567890, time 0.123.
        let rest = s[used..].trim_start();
        let (time, _) = scan_float(rest)?;
        Some(Stamp { count, time })
    }
}

impl fmt::Display for Stamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_envelope())
    }
}

/// `%d`: the longest leading integer and its length; out-of-range values saturate.
fn scan_int(s: &str) -> Option<(i32, usize)> {
    let b = s.as_bytes();
    let sign = usize::from(matches!(b.first(), Some(b'-' | b'+')));
    let digits = b[sign..].iter().take_while(|c| c.is_ascii_digit()).count();
    if digits == 0 {
        return None;
    }
    let end = sign + digits;
    let v: i64 = s[..end]
        .parse()
        .unwrap_or(if b[0] == b'-' { i64::MIN } else { i64::MAX });
    Some((v.clamp(i32::MIN as i64, i32::MAX as i64) as i32, end))
}

/// `%lg`: the longest leading prefix that is a decimal float, and its length (found in one
/// pass: an envelope is outside input, and trying every prefix would cost quadratic time).
fn scan_float(s: &str) -> Option<(f64, usize)> {
    let n = float_prefix_len(s);
    s[..n].parse::<f64>().ok().map(|v| (v, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn envelope_text_matches_yarp() {
        // From proto/vectors/bottles-tcp.txt: Stamp(7, 1600000000.123456) travels as
        // "D 7 1600000000.12346".
        assert_eq!(
            Stamp::new(7, 1600000000.123456).to_yarp_envelope(),
            "7 1600000000.12346"
        );
        assert_eq!(
            Stamp::new(3, 1600000001.5).to_yarp_envelope(),
            "3 1600000001.5"
        );
    }

    #[test]
    fn our_envelope_survives_the_trip() {
        for t in [
            1600000000.123456,
            1797168795.481794,
            0.1,
            1e-9,
            12345.678901234567,
        ] {
            let s = Stamp::new(42, t);
            assert_eq!(Stamp::parse(&s.to_envelope()), Some(s));
        }
    }

    #[test]
    fn parse_like_sscanf() {
        assert_eq!(
            Stamp::parse("7 1600000000.12346"),
            Some(Stamp::new(7, 1600000000.12346))
        );
        assert_eq!(Stamp::parse("7"), None);
        assert_eq!(Stamp::parse("x 1"), None);
        assert_eq!(Stamp::parse("3 1.5 frame0"), Some(Stamp::new(3, 1.5)));
        // yarpdataplayer's one-float envelope: YARP reads count = integer part, time = the rest.
        assert_eq!(
            Stamp::parse("1634567890.12345600128"),
            Some(Stamp::new(1634567890, 0.12345600128))
        );
    }

    #[test]
    fn sequence_wraps() {
        assert_eq!(Stamp::new(i32::MAX, 0.0).next(1.0), Stamp::new(0, 1.0));
        assert_eq!(Stamp::INVALID.next(2.0).count, 0);
    }
}
