//! The mcast carrier's extra header and the connection qualifiers YARP carries in a sender name
//! (`docs/yarp-protocol.md` §2.3, §2.11), as YARP 3.5's `McastCarrier` and `Protocol` write them.
//!
//! An mcast writer sends tcp's header (magic with specifier 1, sender name), then
//! [`MCAST_HEADER_LEN`] bytes: the IPv4 group (4 bytes) and the UDP port (big-endian). No header
//! reply; the datagrams then go to the group, framed as udp's ([`crate::datagram`]).
//!
//! A carrier asked for as `mcast+recv.bayer+method.nearest` travels as a sender name
//! `/icub/cam/left (recv bayer) (method nearest)`: every `+` opens a group, every `.` is a
//! space (`Protocol::getSenderSpecifier`). [`SenderSpec`] reads it back; [`Debayer`] is what
//! `(recv bayer)` asks of the reader, with YARP's bayer carrier's defaults.

use crate::carrier::Progress;
use std::fmt;
use std::net::Ipv4Addr;

/// Bytes after the sender name on an mcast connection: IPv4 group, then UDP port big-endian.
pub const MCAST_HEADER_LEN: usize = 6;

/// The group YARP's writer falls back to when the name server gives it none
/// (`McastCarrier::sendHeader`): every such writer shares it.
pub const FALLBACK_GROUP: McastGroup = McastGroup {
    addr: Ipv4Addr::new(224, 3, 1, 1),
    port: 11000,
};

/// The multicast group and port an mcast writer sends its datagrams to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct McastGroup {
    /// The IPv4 group address.
    pub addr: Ipv4Addr,
    /// The UDP port on the group.
    pub port: u16,
}

/// Why an mcast header or a sender name's qualifiers cannot be used.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum McastError {
    /// The header names an address that is not an IPv4 multicast group (224.0.0.0/4).
    #[error("mcast header names {0}, which is not a multicast group")]
    NotMulticast(Ipv4Addr),
    /// The header names UDP port 0.
    #[error("mcast header names UDP port 0")]
    PortZero,
    /// The text after the port name is not a sequence of `(key value…)` groups.
    #[error("sender name qualifiers {0:?} are not (key value) groups")]
    BadQualifiers(String),
    /// A `recv` modifier this reader does not have.
    #[error("(recv {0}) asks for a receive modifier this reader does not have (only bayer)")]
    UnknownRecv(String),
    /// A qualifier of the bayer modifier with a value YARP's bayer carrier does not know.
    #[error("({key} {value}) is not a bayer {key}; {known}")]
    BadBayer {
        /// The qualifier's key (`method`, `order`, `size`).
        key: &'static str,
        /// The value given.
        value: String,
        /// What would have been accepted.
        known: &'static str,
    },
}

impl McastGroup {
    /// The 6 bytes an mcast writer sends after its sender name.
    pub fn encode(&self) -> [u8; MCAST_HEADER_LEN] {
        let [a, b, c, d] = self.addr.octets();
        let [hi, lo] = self.port.to_be_bytes();
        [a, b, c, d, hi, lo]
    }

    /// Decodes the 6 bytes after an mcast sender name. YARP's reader takes any address; we
    /// refuse what cannot be joined (not 224.0.0.0/4, or port 0) rather than fail later.
    pub fn decode(buf: &[u8]) -> Result<Progress<McastGroup>, McastError> {
        let Some(b) = buf.get(..MCAST_HEADER_LEN) else {
            return Ok(Progress::Need(MCAST_HEADER_LEN - buf.len()));
        };
        let addr = Ipv4Addr::new(b[0], b[1], b[2], b[3]);
        let port = u16::from_be_bytes([b[4], b[5]]);
        if !addr.is_multicast() {
            return Err(McastError::NotMulticast(addr));
        }
        if port == 0 {
            return Err(McastError::PortZero);
        }
        Ok(Progress::Done(McastGroup { addr, port }, MCAST_HEADER_LEN))
    }
}

impl fmt::Display for McastGroup {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.addr, self.port)
    }
}

/// A sender name read as YARP writes it: the port name, then `(key value…)` qualifiers.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SenderSpec {
    /// The writer's port name.
    pub port: String,
    /// The qualifiers in order: key, then the words after it joined by single spaces.
    pub qualifiers: Vec<(String, String)>,
}

impl SenderSpec {
    /// Reads a sender name. The qualifiers YARP writes are flat groups of words; anything else
    /// (nesting, quotes, an unclosed group, a word outside a group) is refused, naming it.
    pub fn parse(sender: &str) -> Result<SenderSpec, McastError> {
        let sender = sender.trim();
        let (port, mut rest) = match sender.find(char::is_whitespace) {
            Some(i) => (&sender[..i], sender[i..].trim_start()),
            None => (sender, ""),
        };
        let bad = || McastError::BadQualifiers(sender[port.len()..].trim().to_string());
        let mut qualifiers = Vec::new();
        while !rest.is_empty() {
            let body = rest.strip_prefix('(').ok_or_else(bad)?;
            let end = body.find(')').ok_or_else(bad)?;
            let group = &body[..end];
            if group.contains(['(', '"', '\'']) {
                return Err(bad());
            }
            let mut words = group.split_whitespace();
            let key = words.next().ok_or_else(bad)?;
            let value = words.collect::<Vec<_>>().join(" ");
            qualifiers.push((key.to_string(), value));
            rest = body[end + 1..].trim_start();
        }
        Ok(SenderSpec {
            port: port.to_string(),
            qualifiers,
        })
    }

    /// The sender name YARP's `Protocol::getSenderSpecifier` makes from a port name and the
    /// carrier as asked for (`mcast+recv.bayer+method.nearest`): `+` opens a group, `.` is a
    /// space.
    pub fn from_carrier(port: &str, carrier: &str) -> SenderSpec {
        let qualifiers = carrier
            .split('+')
            .skip(1)
            .filter_map(|part| {
                let mut words = part.split('.');
                let key = words.next().filter(|k| !k.is_empty())?;
                Some((key.to_string(), words.collect::<Vec<_>>().join(" ")))
            })
            .collect();
        SenderSpec {
            port: port.to_string(),
            qualifiers,
        }
    }

    /// The value of the first qualifier named `key`, as YARP's `Bottle::find` gives it.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.qualifiers
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// What `(recv …)` asks of the reader: nothing, or debayering with the bayer qualifiers;
    /// any other modifier is refused, naming it.
    pub fn recv(&self) -> Result<Option<Debayer>, McastError> {
        match self.get("recv") {
            None => Ok(None),
            Some("bayer") => Debayer::from_spec(self).map(Some),
            Some(other) => Err(McastError::UnknownRecv(other.to_string())),
        }
    }
}

impl fmt::Display for SenderSpec {
    /// The sender name as YARP sends it: `PORT (key value) …`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.port)?;
        for (k, v) in &self.qualifiers {
            if v.is_empty() {
                write!(f, " ({k})")?;
            } else {
                write!(f, " ({k} {v})")?;
            }
        }
        Ok(())
    }
}

/// A demosaicing method of YARP's bayer carrier (libdc1394's).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BayerMethod {
    /// Adaptive homogeneity-directed.
    Ahd,
    /// Bilinear interpolation: the default.
    Bilinear,
    /// Half-size output, one rgb pixel per 2×2 cell (implies `(size half)`).
    Downsample,
    /// Edge-sensing interpolation.
    Edgesense,
    /// High-quality linear interpolation.
    Hqlinear,
    /// Nearest neighbour.
    Nearest,
    /// Simple: each 2×2 cell's colours copied.
    Simple,
    /// Variable number of gradients.
    Vng,
}

const BAYER_METHODS: &str = "try: ahd bilinear downsample edgesense hqlinear nearest simple vng";

impl BayerMethod {
    /// The method named as YARP's bayer carrier names it.
    pub fn parse(name: &str) -> Option<BayerMethod> {
        Some(match name {
            "ahd" => BayerMethod::Ahd,
            "bilinear" => BayerMethod::Bilinear,
            "downsample" => BayerMethod::Downsample,
            "edgesense" => BayerMethod::Edgesense,
            "hqlinear" => BayerMethod::Hqlinear,
            "nearest" => BayerMethod::Nearest,
            "simple" => BayerMethod::Simple,
            "vng" => BayerMethod::Vng,
            _ => return None,
        })
    }

    /// The name YARP's bayer carrier gives the method (what [`BayerMethod::parse`] reads).
    pub fn name(self) -> &'static str {
        match self {
            BayerMethod::Ahd => "ahd",
            BayerMethod::Bilinear => "bilinear",
            BayerMethod::Downsample => "downsample",
            BayerMethod::Edgesense => "edgesense",
            BayerMethod::Hqlinear => "hqlinear",
            BayerMethod::Nearest => "nearest",
            BayerMethod::Simple => "simple",
            BayerMethod::Vng => "vng",
        }
    }
}

/// Where the colours sit in the top-left 2×2 cell of a Bayer mosaic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BayerOrder {
    /// Green, red / blue, green: the default.
    Grbg,
    /// Green, blue / red, green.
    Gbrg,
    /// Red, green / green, blue.
    Rggb,
    /// Blue, green / green, red.
    Bggr,
}

impl BayerOrder {
    /// The order as YARP's `BayerCarrier::setFormat` reads it: only the first two letters count
    /// (green first or not, red in the first two or not), in either case.
    pub fn parse(name: &str) -> Option<BayerOrder> {
        let b = name.as_bytes();
        if b.len() < 2 {
            return None;
        }
        let green_first = b[0].eq_ignore_ascii_case(&b'g');
        let red_top = b[0].eq_ignore_ascii_case(&b'r') || b[1].eq_ignore_ascii_case(&b'r');
        Some(match (green_first, red_top) {
            (true, true) => BayerOrder::Grbg,
            (true, false) => BayerOrder::Gbrg,
            (false, true) => BayerOrder::Rggb,
            (false, false) => BayerOrder::Bggr,
        })
    }
}

/// What `(recv bayer)` asks of a reader: turn mono Bayer frames into rgb.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Debayer {
    /// The demosaicing method (`(method …)`, default bilinear).
    pub method: BayerMethod,
    /// The mosaic's layout (`(order …)`, default grbg).
    pub order: BayerOrder,
    /// Half-size output (`(size half)`, or the downsample method).
    pub half: bool,
}

impl Debayer {
    /// The bayer qualifiers of `spec`, with YARP's defaults for those not given.
    pub fn from_spec(spec: &SenderSpec) -> Result<Debayer, McastError> {
        let method = match spec.get("method") {
            None => BayerMethod::Bilinear,
            Some(m) => BayerMethod::parse(m).ok_or_else(|| McastError::BadBayer {
                key: "method",
                value: m.to_string(),
                known: BAYER_METHODS,
            })?,
        };
        let order = match spec.get("order") {
            None => BayerOrder::Grbg,
            Some(o) => BayerOrder::parse(o).ok_or_else(|| McastError::BadBayer {
                key: "order",
                value: o.to_string(),
                known: "try: grbg gbrg rggb bggr",
            })?,
        };
        // YARP halves only for `half`; any other size value is full size, as there.
        let half = spec.get("size") == Some("half") || method == BayerMethod::Downsample;
        Ok(Debayer {
            method,
            order,
            half,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_yarp_names_reads_back_under_its_name() {
        for word in BAYER_METHODS.trim_start_matches("try: ").split(' ') {
            assert_eq!(BayerMethod::parse(word).map(BayerMethod::name), Some(word));
        }
    }

    #[test]
    fn the_group_is_four_address_bytes_then_the_port_big_endian() {
        // YARP's sendHeader: block[4] = port / 256, block[5] = port % 256.
        let g = McastGroup {
            addr: Ipv4Addr::new(224, 1, 2, 3),
            port: 10002,
        };
        // 10002 = 39 * 256 + 18.
        assert_eq!(g.encode(), [224, 1, 2, 3, 39, 18]);
        assert_eq!(McastGroup::decode(&g.encode()), Ok(Progress::Done(g, 6)));
        assert_eq!(
            FALLBACK_GROUP.encode(),
            [224, 3, 1, 1, 0x2a, 0xf8],
            "224.3.1.1:11000"
        );
    }

    #[test]
    fn a_short_or_unjoinable_header_is_waited_for_or_refused() {
        assert_eq!(McastGroup::decode(&[224, 3]), Ok(Progress::Need(4)));
        assert_eq!(McastGroup::decode(&[]), Ok(Progress::Need(6)));
        assert_eq!(
            McastGroup::decode(&[10, 0, 0, 1, 0x2a, 0xf8]),
            Err(McastError::NotMulticast(Ipv4Addr::new(10, 0, 0, 1)))
        );
        assert_eq!(
            McastGroup::decode(&[239, 0, 0, 1, 0, 0]),
            Err(McastError::PortZero)
        );
    }

    #[test]
    fn the_icub_bayer_carrier_reads_back_from_its_sender_name() {
        let spec = SenderSpec::from_carrier("/icub/cam/left", "mcast+recv.bayer+method.nearest");
        assert_eq!(
            spec.to_string(),
            "/icub/cam/left (recv bayer) (method nearest)"
        );
        let read = SenderSpec::parse("/icub/cam/left (recv bayer) (method nearest)").unwrap();
        assert_eq!(read, spec);
        assert_eq!(read.port, "/icub/cam/left");
        assert_eq!(
            read.recv(),
            Ok(Some(Debayer {
                method: BayerMethod::Nearest,
                order: BayerOrder::Grbg,
                half: false,
            }))
        );
    }

    #[test]
    fn plain_names_and_yarps_other_modifiers_parse() {
        let plain = SenderSpec::parse("/w").unwrap();
        assert_eq!((plain.port.as_str(), plain.qualifiers.len()), ("/w", 0));
        assert_eq!(plain.recv(), Ok(None));
        // BayerCarrier.h's own example: tcp+recv.bayer+size.half+order.bggr.
        let s = SenderSpec::from_carrier("/c", "tcp+recv.bayer+size.half+order.bggr");
        assert_eq!(s.to_string(), "/c (recv bayer) (size half) (order bggr)");
        assert_eq!(
            SenderSpec::parse(&s.to_string()).unwrap().recv(),
            Ok(Some(Debayer {
                method: BayerMethod::Bilinear,
                order: BayerOrder::Bggr,
                half: true,
            }))
        );
        let pm = SenderSpec::parse("/w  (recv portmonitor)   (file  my.lua)").unwrap();
        assert_eq!(pm.get("file"), Some("my.lua"));
        assert_eq!(
            pm.recv(),
            Err(McastError::UnknownRecv("portmonitor".into()))
        );
    }

    #[test]
    fn qualifiers_that_are_not_flat_groups_are_refused_by_name() {
        for bad in [
            "/w recv bayer",
            "/w (recv bayer",
            "/w (recv (bayer))",
            "/w (\"recv\" bayer)",
            "/w ()",
        ] {
            let e = SenderSpec::parse(bad).unwrap_err();
            assert_eq!(e, McastError::BadQualifiers(bad[3..].to_string()), "{bad}");
        }
    }

    #[test]
    fn bayer_values_follow_yarps_bayer_carrier() {
        let with = |q: &str| SenderSpec::parse(&format!("/c (recv bayer) {q}")).unwrap();
        assert!(with("(method downsample)").recv().unwrap().unwrap().half);
        assert!(!with("(size full)").recv().unwrap().unwrap().half);
        // setFormat looks at two letters only, in either case.
        assert_eq!(BayerOrder::parse("RG"), Some(BayerOrder::Rggb));
        assert_eq!(BayerOrder::parse("gbxx"), Some(BayerOrder::Gbrg));
        assert_eq!(BayerOrder::parse("g"), None);
        let e = with("(method fancy)").recv().unwrap_err();
        assert!(e.to_string().contains("(method fancy)"), "{e}");
        assert!(e.to_string().contains("nearest"), "{e}");
        let e = with("(order x)").recv().unwrap_err();
        assert!(e.to_string().contains("(order x)"), "{e}");
    }

    #[test]
    fn an_mcast_connection_header_is_tcps_then_the_group() {
        use crate::carrier::ConnectionHeader;
        use crate::carrier::{decode_connection_header, encode_connection_header, Carrier};
        let sender = "/icub/cam/left (recv bayer) (method nearest)";
        let group = McastGroup {
            addr: Ipv4Addr::new(224, 1, 1, 7),
            port: 10015,
        };
        let mut bytes = encode_connection_header(Carrier::Mcast, sender).unwrap();
        let header_len = bytes.len();
        assert_eq!(header_len, 8 + 4 + sender.len() + 1);
        bytes.extend_from_slice(&group.encode());
        let Progress::Done(header, used) = decode_connection_header(&bytes).unwrap() else {
            panic!("whole header undecoded");
        };
        assert_eq!(
            header,
            ConnectionHeader::Known {
                carrier: Carrier::Mcast,
                sender: sender.into()
            }
        );
        assert_eq!(used, header_len);
        assert_eq!(
            McastGroup::decode(&bytes[used..]),
            Ok(Progress::Done(group, 6))
        );
        let spec = SenderSpec::parse(sender).unwrap();
        assert_eq!(spec.recv().unwrap().unwrap().method, BayerMethod::Nearest);
    }

    #[test]
    fn real_yarps_mcast_header_decodes() {
        use crate::carrier::{decode_connection_header, Carrier, ConnectionHeader};
        // Recorded from real YARP 3.5.0 (`yarp write /mc/w`, then `yarp connect /mc/w /mc/fake
        // mcast+recv.bayer+method.nearest` to a listening socket registered as /mc/fake); its
        // yarpserver had just handed out the group 224.1.1.3:10374 as /tmp/port/1.
        let real: &[u8] = &[
            0x59, 0x41, 0x62, 0x1e, 0x00, 0x00, 0x52, 0x50, 0x24, 0x00, 0x00, 0x00, 0x2f, 0x6d,
            0x63, 0x2f, 0x77, 0x20, 0x28, 0x72, 0x65, 0x63, 0x76, 0x20, 0x62, 0x61, 0x79, 0x65,
            0x72, 0x29, 0x20, 0x28, 0x6d, 0x65, 0x74, 0x68, 0x6f, 0x64, 0x20, 0x6e, 0x65, 0x61,
            0x72, 0x65, 0x73, 0x74, 0x29, 0x00, 0xe0, 0x01, 0x01, 0x03, 0x28, 0x86,
        ];
        let Progress::Done(header, used) = decode_connection_header(real).unwrap() else {
            panic!("real header undecoded");
        };
        let ConnectionHeader::Known {
            carrier: Carrier::Mcast,
            sender,
        } = header
        else {
            panic!("not mcast: {header:?}");
        };
        assert_eq!(sender, "/mc/w (recv bayer) (method nearest)");
        assert_eq!(
            McastGroup::decode(&real[used..]),
            Ok(Progress::Done(
                McastGroup {
                    addr: Ipv4Addr::new(224, 1, 1, 3),
                    port: 10374
                },
                6
            ))
        );
        assert_eq!(used + 6, real.len());
        // What we would send for the same connection is what YARP sent.
        let ours = SenderSpec::from_carrier("/mc/w", "mcast+recv.bayer+method.nearest");
        assert_eq!(ours.to_string(), sender);
        assert_eq!(
            SenderSpec::parse(&sender)
                .unwrap()
                .recv()
                .unwrap()
                .unwrap()
                .method,
            BayerMethod::Nearest
        );
    }

    proptest::proptest! {
        #[test]
        fn any_sender_name_parses_or_is_refused_without_panic(sender in "\\PC{0,200}") {
            if let Ok(spec) = SenderSpec::parse(&sender) {
                proptest::prop_assert!(!spec.port.contains(char::is_whitespace));
                let _ = spec.recv();
            }
        }

        #[test]
        fn a_carrier_with_qualifiers_survives_the_sender_name(
            port in "/[a-z]{1,8}(/[a-z]{1,8}){0,3}",
            parts in proptest::collection::vec("[a-z]{1,6}(\\.[a-z0-9_]{1,6}){0,2}", 0..5),
        ) {
            let carrier = std::iter::once("mcast".to_string()).chain(parts).collect::<Vec<_>>().join("+");
            let spec = SenderSpec::from_carrier(&port, &carrier);
            proptest::prop_assert_eq!(SenderSpec::parse(&spec.to_string()), Ok(spec));
        }
    }
}
