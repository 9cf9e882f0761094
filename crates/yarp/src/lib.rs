//! [YARP](https://www.yarp.it) 3.5 ports on tokio, speaking the wire protocol natively (no YARP
//! library linked): output and input ports, RPC servers and clients, a name-server client, an
//! embedded name server, and the admin calls YARP's tools make. They interoperate with
//! `yarpserver`, `yarp read`/`write`/`rpc`, `yarpdatadumper` and C++ or Python YARP programs, over
//! the tcp, fast_tcp, text, text_ack and udp carriers. The protocol itself is the sans-IO
//! `yarp_proto` crate; this one moves its bytes and owns the connections.
//!
//! | module | holds |
//! |---|---|
//! | [`output`] | `OutputPort`: writes to any number of readers, one bounded queue each |
//! | [`input`] | `InputPort`: reads from any number of writers (YARP `BufferedPort` semantics) |
//! | [`message`] | `Payload` (a message on its way out) and `Delivery` (one that arrived) |
//! | [`port`] | `PortOptions` and the machinery every port shares, split as YARP's `PortCore` |
//! | [`rpc`] | `RpcServer` and `RpcClient` |
//! | [`remote`] | talking to other ports by name: `connect`, `disconnect`, admin calls, lookups |
//! | [`nameclient`] | `NameClient`: register, query, list, set, get, unregister |
//! | [`nameserver`] | `NameServer`: an embedded name server |
//! | [`conf`] | where the name server is: `yarp.conf` and the environment, as YARP finds them |
//! | [`addr`] | this host's addresses, and the one ports register (`YARP_IP`, skipping bridges) |
//! | [`connection`] | one framed YARP connection on a TCP socket, either side |
//! | [`http`] | a browser on a port: the index page, the owner's pages, an image port's MJPEG |
//! | [`udp`] | the udp carrier's datagram sockets, and what they lost (`UdpStats`) |
//! | [`warnings`] | rate-limited warnings about misbehaving peers |
//!
//! A peer that breaks the protocol loses its own connection, with one rate-limited `tracing`
//! warning; the port keeps serving the others. Every read is bounded; a slow reader loses its
//! oldest messages (counted) and never holds up a writer.
//!
//! ```no_run
//! use std::time::Duration;
//! use yarp::input::InputPort;
//! use yarp::nameclient::NameClient;
//! use yarp::output::OutputPort;
//! use yarp::port::PortOptions;
//! use yarp_proto::bottle::Bottle;
//! use yarp_proto::carrier::Carrier;
//! use yarp_proto::stamp::Stamp;
//!
//! # async fn demo() -> Result<(), Box<dyn std::error::Error>> {
//! let names = NameClient::locate()?; // the name server `yarp.conf` names
//! let out = OutputPort::open("/me/out:o", &names, PortOptions::default()).await?;
//! let inp = InputPort::open("/me/in:i", &names, PortOptions::default()).await?;
//! out.connect("/me/in:i", Carrier::Tcp).await?;
//! out.write(&Bottle::new().with(1).with("hello"), Some(Stamp::new(0, 1.7e9)));
//! let got = inp.read_timeout(Duration::from_secs(1)).await.expect("a message");
//! assert_eq!(got.bottle()?.to_text(), "1 hello");
//! out.close().await?;
//! inp.close().await?;
//! # Ok(())
//! # }
//! ```
//!
//! `examples/` has a reader, a writer and an RPC server that talk to real YARP.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod addr;
pub mod conf;
pub mod connection;
pub mod discovery;
pub mod http;
pub mod input;
pub mod message;
pub mod nameclient;
pub mod nameserver;
pub mod output;
pub mod port;
pub mod remote;
pub mod rpc;
pub mod udp;
pub mod warnings;

/// The README's example, compiled as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeExamples;
