//! One service per name: before the service registers its ports, the name server is asked who
//! holds each name now, and each holder whether it still answers (the admin `[ver]` that
//! `yarp exists` sends). A name whose holder answers belongs to a running port: registering over
//! it would leave that port running and unreachable by name (YARP does so, yarp#2520), so the
//! service refuses unless told to take the names over. A name whose holder does not answer is
//! left over from a port that died without unregistering, and is taken as free.
//!
//! The check is made once, at start-up: two services started in the same instant can both find
//! the names free. Every request is bounded in time; a name server that does not answer is the
//! registration's business (it fails with its own error).

use std::net::SocketAddr;
use std::time::Duration;
use yarp::nameclient::NameClient;
use yarp::remote::{admin_call_at, registration_addr};
use yarp_proto::admin::AdminRequest;
use yarp_proto::bottle::Bottle;

/// How long a holder has to answer `[ver]`.
pub const HOLDER_TIMEOUT: Duration = Duration::from_secs(2);

/// A port name held by a port that still answers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    /// The name.
    pub name: String,
    /// Where its holder listens.
    pub addr: SocketAddr,
}

/// The names of `ports` whose registered holders still answer (in the order given). Names the
/// name server does not know, and holders that refuse the connection or do not answer within
/// `timeout`, are free. A name server that cannot be asked counts as knowing no holder.
pub async fn live_holders(names: &NameClient, ports: &[String], timeout: Duration) -> Vec<Holder> {
    let ver = AdminRequest::Ver.to_bottle();
    let mut held = Vec::new();
    for name in ports {
        let Ok(Some(reg)) = names.query(name).await else {
            continue;
        };
        if reg.carrier != "tcp" {
            continue;
        }
        let addr = registration_addr(&reg);
        if answers(addr, &ver, timeout).await {
            held.push(Holder {
                name: name.clone(),
                addr,
            });
        }
    }
    held
}

async fn answers(addr: SocketAddr, ver: &Bottle, timeout: Duration) -> bool {
    admin_call_at(addr, ver, timeout).await.is_ok()
}
