//! An RPC server: answers requests as `yarp rpcserver` does, here a small calculator. Any YARP
//! RPC client can call it (`yarp rpc`, a C++ `RpcClient`, Python `yarp.RpcClient`).
//!
//! ```sh
//! yarpserver &                                          # or `careful yarp server`
//! cargo run -p yarp --example rpc_server -- /calc &
//! yarp rpc /calc                                        # then type: add 1 2.5   (Response: 3.5)
//! ```
//!
//! Argument: the port name (default `/calc`). Serves until Ctrl-C. The name server is the one
//! `yarp.conf` names.

use std::future::Future;
use yarp::nameclient::NameClient;
use yarp::port::PortOptions;
use yarp::remote::PortError;
use yarp::rpc::RpcServer;
use yarp_proto::bottle::{Bottle, Value, Vocab};

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args().nth(1).unwrap_or_else(|| "/calc".into());
    let names = NameClient::locate()?;
    serve(&names, &name, async {
        let _ = tokio::signal::ctrl_c().await;
    })
    .await?;
    Ok(())
}

/// The answer to one request: `add X Y …` is the sum, `echo …` the same values, `help` the
/// commands; anything else `[fail]` and why.
pub fn answer(request: Bottle) -> Bottle {
    match request.get(0).and_then(Value::as_str) {
        Some("add") => {
            let terms: Option<Vec<f64>> = request.iter().skip(1).map(Value::as_f64).collect();
            match terms {
                Some(t) => Bottle::new().with(t.iter().sum::<f64>()),
                None => fail("add takes numbers"),
            }
        }
        Some("echo") => Bottle(request.iter().skip(1).cloned().collect()),
        Some("help") => Bottle::new()
            .with(Vocab::new("many"))
            .with("add X Y ...")
            .with("echo ..."),
        _ => fail("unknown command (try help)"),
    }
}

fn fail(why: &str) -> Bottle {
    Bottle::new().with(Vocab::new("fail")).with(why)
}

/// Opens the RPC port `name`, answers every request with [`answer`] until `stop` completes,
/// then closes the port.
pub async fn serve(
    names: &NameClient,
    name: &str,
    stop: impl Future<Output = ()>,
) -> Result<(), PortError> {
    // The handler is quick and never blocks: it runs on the connection's task.
    let server = RpcServer::open_inline(name, names, PortOptions::default(), answer).await?;
    stop.await;
    server.close().await
}
