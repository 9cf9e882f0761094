//! Loopback plumbing shared by the port tests: an embedded name server with a client that asks
//! it, and FIFO readers.
#![allow(dead_code)]

use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::{NameServer, NameServerHandle};
use yarp::port::{InputPolicy, PortOptions};

/// The embedded name server on loopback port 0, and a client for it.
pub async fn loopback_names() -> (NameServerHandle, NameClient) {
    let ns = NameServer::bind("127.0.0.1:0").await.unwrap();
    let names = NameClient::new("127.0.0.1", ns.local_addr().port());
    (ns, names)
}

/// An input port `name` that keeps up to `bound` unread messages, oldest first.
pub async fn fifo_reader(name: &str, names: &NameClient, bound: usize) -> InputPort {
    InputPort::open(
        name,
        names,
        PortOptions {
            input_policy: InputPolicy::Fifo { bound },
            ..PortOptions::default()
        },
    )
    .await
    .unwrap()
}
