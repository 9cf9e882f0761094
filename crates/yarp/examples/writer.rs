//! A writer: opens an output port and sends a Bottle with a Stamp every `PERIOD`, as a sensor
//! module would. Any YARP reader can take it.
//!
//! ```sh
//! yarpserver &                                          # or `careful yarp server`
//! yarp read /reader envelope &                          # a real YARP reader
//! cargo run -p yarp --example writer -- /writer /reader 10
//! ```
//!
//! Arguments: the port name (default `/writer`), a reader to connect to (else it waits until one
//! connects, e.g. `yarp connect /writer /reader`), and how many messages (default 10). The name
//! server is the one `yarp.conf` names (`yarp conf`), as for every YARP program.

use std::time::{Duration, SystemTime, UNIX_EPOCH};
use yarp::nameclient::NameClient;
use yarp::output::OutputPort;
use yarp::port::PortOptions;
use yarp::remote::PortError;
use yarp_proto::bottle::Bottle;
use yarp_proto::carrier::Carrier;
use yarp_proto::stamp::Stamp;

/// Time between messages.
const PERIOD: Duration = Duration::from_millis(100);

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let name = args.next().unwrap_or_else(|| "/writer".into());
    let reader = args.next();
    let count = args.next().map(|n| n.parse()).transpose()?.unwrap_or(10);
    let names = NameClient::locate()?;
    write(&names, &name, reader.as_deref(), count, PERIOD).await?;
    Ok(())
}

/// The message number `k`: the count, a word, a float.
pub fn message(k: u32) -> Bottle {
    Bottle::new()
        .with(k as i32)
        .with("hello from yarp-rs")
        .with(f64::from(k) * 0.5)
}

/// Opens `name`, connects it to `reader` if given (else waits for a reader to connect), sends
/// `count` messages `period` apart, each with a Stamp (count, seconds since the epoch), waits
/// until the readers have them, and closes the port.
pub async fn write(
    names: &NameClient,
    name: &str,
    reader: Option<&str>,
    count: u32,
    period: Duration,
) -> Result<(), PortError> {
    let port = OutputPort::open(name, names, PortOptions::default()).await?;
    match reader {
        Some(r) => port.connect(r, Carrier::Tcp).await?,
        None => {
            eprintln!("{name}: waiting for a reader (`yarp read /reader {name}`)");
            while port.outputs().is_empty() {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
    let mut stamp = Stamp::new(0, now());
    for k in 0..count {
        port.write(message(k), Some(stamp));
        tokio::time::sleep(period).await;
        stamp = stamp.next(now());
    }
    if !port.flush(Duration::from_secs(5)).await {
        eprintln!("{name}: a reader did not take everything within 5 s");
    }
    port.close().await
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
