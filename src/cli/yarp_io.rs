//! `careful yarp read|write|connect|disconnect|rpc`: the everyday `yarp` companion commands,
//! over this crate's ports, printing what `yarp read` and `yarp rpc` print.

use anyhow::{bail, Context};
use clap::Args;
use std::process::ExitCode;
use std::time::{Duration, SystemTime};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::output::OutputPort;
use yarp::port::{InputPolicy, PortOptions};
use yarp::rpc::RpcClient;
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;
use yarp_proto::stamp::Stamp;

/// Where the name server is: `--server HOST:PORT`, else the YARP conf file (shared by every
/// `careful yarp` command that asks a name server).
#[derive(Args, Debug, Clone, Default)]
pub struct NameServerArg {
    /// `HOST:PORT` of the name server (default: from the YARP conf file).
    #[arg(long, value_name = "HOST:PORT")]
    pub server: Option<String>,
}

impl NameServerArg {
    /// The name client these options point to.
    pub fn client(&self) -> anyhow::Result<NameClient> {
        match &self.server {
            Some(s) => {
                let (host, port) = s
                    .rsplit_once(':')
                    .with_context(|| format!("--server {s:?}: expected HOST:PORT"))?;
                let port: u16 = port
                    .parse()
                    .with_context(|| format!("--server {s:?}: port {port:?} is not a number"))?;
                let env = yarp::conf::process_env();
                Ok(NameClient::new(host, port).with_own_address(yarp::conf::address_wanted(&env)))
            }
            None => Ok(NameClient::locate()?),
        }
    }
}

fn parse_carrier(name: &str) -> anyhow::Result<Carrier> {
    match Carrier::from_name(name) {
        Some(c) if c.is_supported() => Ok(c),
        _ => bail!("carrier {name:?} is not supported (use tcp, fast_tcp, text, text_ack or udp)"),
    }
}

/// `careful yarp read /r [SRC] [--envelope]`.
#[derive(Args, Debug)]
pub struct ReadArgs {
    /// Name of the input port to open.
    pub port: String,
    /// A port to connect from (as `yarp read /r /src`).
    pub source: Option<String>,
    /// Print each message's envelope on its own line before the message.
    #[arg(long)]
    pub envelope: bool,
    /// Carrier for the connection from SOURCE.
    #[arg(long, default_value = "tcp")]
    pub carrier: String,
    /// Name server location.
    #[command(flatten)]
    pub names: NameServerArg,
}

/// `careful yarp write /w [DST…]`.
#[derive(Args, Debug)]
pub struct WriteArgs {
    /// Name of the output port to open.
    pub port: String,
    /// Ports to connect to.
    pub destinations: Vec<String>,
    /// Attach an envelope Stamp (count, current time) to every message.
    #[arg(long)]
    pub stamp: bool,
    /// Carrier for the connections to the destinations.
    #[arg(long, default_value = "tcp")]
    pub carrier: String,
    /// Name server location.
    #[command(flatten)]
    pub names: NameServerArg,
}

/// `careful yarp connect SRC DST [CARRIER]`.
#[derive(Args, Debug)]
pub struct ConnectArgs {
    /// Source (output) port.
    pub source: String,
    /// Destination (input) port.
    pub destination: String,
    /// Carrier (default tcp).
    pub carrier: Option<String>,
    /// Name server location.
    #[command(flatten)]
    pub names: NameServerArg,
}

/// `careful yarp disconnect SRC DST`.
#[derive(Args, Debug)]
pub struct DisconnectArgs {
    /// Source (output) port.
    pub source: String,
    /// Destination (input) port.
    pub destination: String,
    /// Name server location.
    #[command(flatten)]
    pub names: NameServerArg,
}

/// `careful yarp rpc /target [admin]`.
#[derive(Args, Debug)]
pub struct RpcArgs {
    /// The port to talk to.
    pub target: String,
    /// `admin` to send admin Bottles (key `a`) instead of data.
    pub mode: Option<String>,
    /// Seconds to wait for each reply.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// Name server location.
    #[command(flatten)]
    pub names: NameServerArg,
}

/// Prints a message as `yarp read` does: an (int32, string) pair prints only the string, and
/// code 1 ends the reader (returns false).
fn print_like_yarp_read(b: &Bottle, envelope: Option<&str>) -> bool {
    let pair = match (b.len(), b.get(0), b.get(1)) {
        (2, Some(Value::Int32(code)), Some(Value::String(s))) => Some((*code, s)),
        _ => None,
    };
    if let Some((1, _)) = pair {
        return false;
    }
    if let Some(env) = envelope {
        let e = Bottle::parse_text(env);
        if !e.is_empty() {
            println!("{e}");
        }
    }
    match pair {
        Some((_, s)) => println!("{s}"),
        None => println!("{b}"),
    }
    true
}

/// Runs `careful yarp read`.
pub async fn read(args: ReadArgs) -> anyhow::Result<ExitCode> {
    let names = args.names.client()?;
    let opts = PortOptions {
        input_policy: InputPolicy::Fifo { bound: 256 },
        ..PortOptions::default()
    };
    let port = InputPort::open(&args.port, &names, opts).await?;
    eprintln!(
        "careful yarp read: {} listening at tcp://{}/",
        port.name(),
        port.addr()
    );
    if let Some(src) = &args.source {
        port.connect_from(src, parse_carrier(&args.carrier)?)
            .await
            .with_context(|| format!("cannot connect {src} to {}", args.port))?;
    }
    loop {
        tokio::select! {
            d = port.read() => {
                let Some(d) = d else { break };
                match d.bottle() {
                    Ok(b) => {
                        let env = args.envelope.then_some(()).and(d.envelope.as_deref());
                        if !print_like_yarp_read(&b, env) {
                            break;
                        }
                    }
                    Err(e) => eprintln!(
                        "careful yarp read: message from {} is not a Bottle: {e}; not printed \
                         (an image or other data: `careful record` stores those)",
                        d.source
                    ),
                }
            }
            _ = tokio::signal::ctrl_c() => break,
        }
    }
    port.close().await?;
    Ok(ExitCode::SUCCESS)
}

/// Runs `careful yarp write`: each stdin line becomes a Bottle.
pub async fn write(args: WriteArgs) -> anyhow::Result<ExitCode> {
    let names = args.names.client()?;
    let carrier = parse_carrier(&args.carrier)?;
    let port = OutputPort::open(&args.port, &names, PortOptions::default()).await?;
    for d in &args.destinations {
        port.connect(d, carrier)
            .await
            .with_context(|| format!("cannot connect {} to {d}", args.port))?;
    }
    // stdin is blocking: a thread feeds the lines in.
    let (tx, mut rx) = tokio::sync::mpsc::channel::<String>(64);
    std::thread::spawn(move || {
        for line in std::io::stdin().lines() {
            let Ok(line) = line else { break };
            if tx.blocking_send(line).is_err() {
                break;
            }
        }
    });
    let mut stamp = Stamp::INVALID;
    loop {
        tokio::select! {
            line = rx.recv() => {
                let Some(line) = line else { break };
                if line.trim().is_empty() {
                    continue;
                }
                let b = Bottle::parse_text(&line);
                let env = if args.stamp {
                    let now = SystemTime::now()
                        .duration_since(SystemTime::UNIX_EPOCH)
                        .map(|d| d.as_secs_f64())
                        .unwrap_or(0.0);
                    stamp = stamp.next(now);
                    Some(stamp)
                } else {
                    None
                };
                port.write(&b, env);
            }
            _ = tokio::signal::ctrl_c() => break,
        }
    }
    port.flush(Duration::from_secs(10)).await;
    port.close().await?;
    Ok(ExitCode::SUCCESS)
}

/// Runs `careful yarp connect`.
pub async fn connect(args: ConnectArgs) -> anyhow::Result<ExitCode> {
    let names = args.names.client()?;
    let carrier = args.carrier.as_deref().map(parse_carrier).transpose()?;
    yarp::remote::connect(&names, &args.source, &args.destination, carrier).await?;
    println!(
        "Success: added connection from {} to {}",
        args.source, args.destination
    );
    Ok(ExitCode::SUCCESS)
}

/// Runs `careful yarp disconnect`.
pub async fn disconnect(args: DisconnectArgs) -> anyhow::Result<ExitCode> {
    let names = args.names.client()?;
    yarp::remote::disconnect(&names, &args.source, &args.destination).await?;
    println!(
        "Success: removed connection from {} to {}",
        args.source, args.destination
    );
    Ok(ExitCode::SUCCESS)
}

/// Runs `careful yarp rpc`: each stdin line is sent, each reply printed as `Response: …`.
pub async fn rpc_session(args: RpcArgs) -> anyhow::Result<ExitCode> {
    let names = args.names.client()?;
    let admin = match args.mode.as_deref() {
        None => false,
        Some("admin") => true,
        Some(m) => bail!("unknown mode {m:?} (only `admin`)"),
    };
    if !(args.timeout > 0.0 && args.timeout.is_finite()) {
        bail!("--timeout must be a positive number of seconds");
    }
    let sender = format!("/careful/rpc/{}", std::process::id());
    let mut client = RpcClient::connect(
        &names,
        &args.target,
        &sender,
        Duration::from_secs_f64(args.timeout),
    )
    .await?;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<String>(16);
    std::thread::spawn(move || {
        for line in std::io::stdin().lines() {
            let Ok(line) = line else { break };
            if tx.blocking_send(line).is_err() {
                break;
            }
        }
    });
    while let Some(line) = rx.recv().await {
        if line.trim().is_empty() {
            continue;
        }
        let req = Bottle::parse_text(&line);
        let reply = if admin {
            client.admin(&req).await?
        } else {
            client.call(&req).await?
        };
        println!("Response: {reply}");
    }
    client.close().await?;
    Ok(ExitCode::SUCCESS)
}
