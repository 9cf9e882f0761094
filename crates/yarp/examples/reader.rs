//! A reader: opens an input port and prints every message that arrives, with its envelope, as
//! `yarp read /reader envelope` does. Any YARP writer can feed it.
//!
//! ```sh
//! yarpserver &                                          # or `careful yarp server`
//! cargo run -p yarp --example reader -- /reader &
//! yarp write /writer /reader                            # then type: 1 2.5 hello (3 4)
//! ```
//!
//! Arguments: the port name (default `/reader`) and how many messages to read before closing
//! (default: until Ctrl-C). The name server is the one `yarp.conf` names.

use yarp::input::InputPort;
use yarp::message::Delivery;
use yarp::nameclient::NameClient;
use yarp::port::{InputPolicy, PortOptions};
use yarp::remote::PortError;
use yarp_proto::bottle::Bottle;

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "/reader".into());
    let count = args.next().map(|n| n.parse()).transpose()?;
    let names = NameClient::locate()?;
    let print = |d: &Delivery, b: &Bottle| match &d.envelope {
        Some(e) => println!("[{e}] {b}"),
        None => println!("{b}"),
    };
    tokio::select! {
        r = read(&names, &name, count, print) => { r?; }
        // Ctrl-C: the port is dropped, which unregisters it.
        _ = tokio::signal::ctrl_c() => {}
    }
    Ok(())
}

/// Opens `name` (keeping up to 64 unread messages in order), hands each message that arrives
/// to `each` with its Bottle until `count` have arrived (`None`: until the port closes), then
/// closes the port. A message that is not a Bottle (an image) is reported and skipped.
pub async fn read(
    names: &NameClient,
    name: &str,
    count: Option<usize>,
    mut each: impl FnMut(&Delivery, &Bottle),
) -> Result<usize, PortError> {
    let opts = PortOptions {
        input_policy: InputPolicy::Fifo { bound: 64 },
        ..PortOptions::default()
    };
    let port = InputPort::open(name, names, opts).await?;
    let mut seen = 0;
    while count.is_none_or(|c| seen < c) {
        let Some(d) = port.read().await else { break };
        match d.bottle() {
            Ok(b) => each(&d, &b),
            Err(e) => eprintln!("{name}: from {}: not a Bottle ({e})", d.source),
        }
        seen += 1;
    }
    port.close().await?;
    Ok(seen)
}
