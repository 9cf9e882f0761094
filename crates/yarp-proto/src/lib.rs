//! The [YARP](https://www.yarp.it) 3.5 wire protocol as sans-IO code: bytes in, values out, and
//! back, with no sockets, no async runtime, no files, no environment and no clock (a time is
//! always a parameter). What moves the bytes is up to the caller; the `yarp` crate does it on
//! tokio.
//!
//! | module | holds |
//! |---|---|
//! | [`bottle`] | `Bottle` and `Value`, the binary form, with limits on depth, count and memory |
//! | [`text`] | the text form, as `yarp write` parses and `yarp read` prints it |
//! | [`floattext`] | float text both ways: YARP's `%.21g`, C's `%g`, `strtod`'s prefix |
//! | [`stamp`] | `Stamp`, the envelope of a message |
//! | [`image`] | `yarp::sig::Image` headers and pixels |
//! | [`command`] | port commands (`d`, `a`, `q`, `/port`, `*`, …) and their envelopes |
//! | [`carrier`] | connection framing: carrier magics, headers, the tcp index, acks, text lines |
//! | [`http`] | a browser on a port: the request parsed with limits, its query, responses and MJPEG parts |
//! | [`datagram`] | the udp carrier's datagrams: CRC-32, numbering, strict reassembly with counted drops |
//! | [`mcast`] | the mcast carrier's group header; a sender name's qualifiers (`(recv bayer) (method nearest)`) |
//! | [`admin`] | the admin dialogue every port answers (`[add]`, `[del]`, `[list]`, `[ver]`) |
//! | [`names`] | the name-server dialogue: requests, registrations, replies, both sides' framing |
//! | [`name_db`] | `NameDb`, a name server's decisions (registrations, numbers, properties) |
//! | [`conf`] | `yarp.conf` and the namespace, interpreted (the caller reads the files) |
//! | [`address`] | which of this host's addresses to register (`YARP_IP`, `--ip`, skipping bridges) |
//! | [`ini`] | `.ini` configuration files as YARP's `ResourceFinder --from` reads them |
//!
//! Every decoder takes the bytes received so far and says [`carrier::Progress::Done`] (the value
//! and the bytes used), [`carrier::Progress::Need`] (how many more, at least) or an error when the
//! bytes can never become valid. Lengths read from the input are checked against limits before
//! anything is allocated from them. The codecs are checked byte for byte against real YARP 3.5
//! traffic and parsing, and fuzzed.
//!
//! ```
//! use yarp_proto::bottle::{Bottle, Value};
//! use yarp_proto::carrier::{decode_connection_header, encode_connection_header};
//! use yarp_proto::carrier::{Carrier, ConnectionHeader, Progress};
//!
//! // A Bottle, from the text a person types at `yarp write` to the bytes on a tcp connection.
//! let b = Bottle::parse_text("1 2.5 hello (3 4)");
//! assert_eq!(b.get(2), Some(&Value::String("hello".into())));
//! assert_eq!(Bottle::decode(&b.to_bytes()).unwrap(), b);
//! assert_eq!(b.to_text(), "1 2.5 hello (3 4)");
//!
//! // A connection header, decoded from however much of it has arrived.
//! let header = encode_connection_header(Carrier::Tcp, "/writer").unwrap();
//! assert!(matches!(decode_connection_header(&header[..5]), Ok(Progress::Need(_))));
//! let Ok(Progress::Done(ConnectionHeader::Known { carrier, sender }, used)) =
//!     decode_connection_header(&header)
//! else {
//!     panic!("a whole header decodes");
//! };
//! assert_eq!((carrier, sender.as_str(), used), (Carrier::Tcp, "/writer", header.len()));
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod address;
pub mod admin;
pub mod bottle;
pub mod carrier;
pub mod command;
pub mod conf;
pub mod datagram;
pub mod discovery;
pub mod floattext;
pub mod http;
pub mod image;
pub mod ini;
pub mod mcast;
pub mod name_db;
pub mod names;
pub mod stamp;
pub mod text;

/// The README's examples, compiled and run as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeExamples;
