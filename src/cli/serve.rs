//! `careful serve`: the online service on YARP ports (see `service::serve` for what runs inside).
//!
//! Options come from the command line and, with `--from file.ini`, from a configuration file in
//! the form YARP modules read (`yarp::ini`): a top-level `key value` is the option `--key`, a
//! `key value` in `[group]` is `--group-key` (underscores read as dashes), a flag takes
//! `true`/`false`. The command line overrides the file, as ResourceFinder does.

use crate::align::clock::ClockConfig;
use crate::experiment::ports::{self, ServicePort};
use crate::flow::FlowMethod;
use crate::pipeline::{AlignParams, CameraParams, MocapParams};
use crate::service::clocks::{AlignClock, ClockParams};
use crate::service::cpus::{self, CameraCpus};
use crate::service::rpc::Control;
use crate::service::serve::{ServeConfig, Service};
use anyhow::{bail, Context};
use clap::{Args, CommandFactory, Parser};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;
use yarp::nameclient::NameClient;

use yarp_proto::ini::{Ini, MAX_INI_BYTES};

/// Options of `careful serve`.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct ServeArgs {
    /// Port prefix: the service opens NAME/mocap:i, NAME/camera:i, NAME/keys:i,
    /// NAME/prediction:o and NAME/rpc.
    #[arg(long, default_value = ports::DEFAULT_PREFIX, value_name = "NAME")]
    pub name: String,
    /// The address of this host the ports register at, for a host with several interfaces
    /// (yarp#143): one of this host's addresses. Default: `YARP_IP` (a prefix) when set, else
    /// the address the name server sees the registration come from, as with YARP's ports. Each
    /// port listens on the address it is registered at, as YARP's do.
    #[arg(long, value_name = "ADDRESS")]
    pub ip: Option<String>,
    /// Folder of ONNX models with their cards (docs/models.md); the service picks them by card.
    /// A relative folder not found here is looked for beside the installed binary
    /// (PREFIX/share/careful/, scripts/install.sh) and in the source tree it was built from.
    #[arg(long, default_value = "models", value_name = "DIR")]
    pub models: PathBuf,
    /// Reads options from a YARP-style .ini file (`key value`, `[group]` → `--group-key`,
    /// `#` and `//` comments); the command line overrides it.
    #[arg(long, value_name = "FILE.ini")]
    pub from: Option<PathBuf>,
    /// The optical flow the camera path computes: `farneback` (the paper's) or `dis` (about ten
    /// times cheaper, for flow answers within 2 ms; both costs in docs/design.md "Method"). The
    /// flow models used are those trained on it (their card's `input.flow_method`).
    #[arg(long, default_value = "farneback", value_parser = FlowMethod::parse, value_name = "farneback|dis")]
    pub flow: FlowMethod,
    /// Connects the usual sources (--source-mocap, --source-camera, --source-keys) to the
    /// service's inputs, retrying until each exists.
    #[arg(long)]
    pub connect: bool,
    /// The MoCap source --connect connects to NAME/mocap:i.
    #[arg(long, default_value = ports::MOCAP_PORT, value_name = "PORT")]
    pub source_mocap: String,
    /// The camera source --connect connects to NAME/camera:i.
    #[arg(long, default_value = ports::CAMERA_PORT, value_name = "PORT")]
    pub source_camera: String,
    /// The key-press source --connect connects to NAME/keys:i.
    #[arg(long, default_value = ports::KEYS_PORT, value_name = "PORT")]
    pub source_keys: String,
    /// The protocol trial number of the first key press (answers then carry it).
    #[arg(long, value_name = "N")]
    pub first_trial: Option<u32>,
    /// How long a sample waits for the other stream, ms (0: late key presses are applied
    /// retroactively instead, at no cost in latency).
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    pub align_lateness_ms: f64,
    /// A stream silent this long is declared absent, seconds.
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub align_silence_s: f64,
    /// Most items the aligner holds per stream.
    #[arg(long, default_value_t = 4096, value_name = "N")]
    pub align_max_buffered: usize,
    /// A message stamped this many seconds before the newest of its stream went back in time:
    /// with every stream (a recording replayed again) a new run begins, and the service starts
    /// over as after `reset`; alone, that stream's clock changed and it is re-timed. Smaller
    /// steps back are out-of-order delivery, handled by the aligner.
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub align_jump_s: f64,
    /// How long to wait, after messages went back in time while the run still goes on, before
    /// deciding whether a new run began (they are held meanwhile), seconds; also how long
    /// without messages makes a run quiet.
    #[arg(long, default_value_t = 0.5, value_name = "S")]
    pub align_decide_s: f64,
    /// MoCap frames held unread before the writer is made to wait.
    #[arg(long, default_value_t = 4096, value_name = "N")]
    pub mocap_queue: usize,
    /// How often the name server is asked whether the ports are still registered, seconds.
    #[arg(long, default_value_t = 2.0, value_name = "S")]
    pub check_registration_s: f64,
    /// CPUs for the camera path (its Farneback flow per image, docs/design.md "Method"); every
    /// other thread of the service runs on the other CPUs this process may use, so a MoCap answer
    /// never waits behind the flow. `auto`: the upper half when there are two or more, with
    /// Farneback flow (DIS flow, ten times cheaper, runs unpinned: pinning only added a hop);
    /// `off`: no pinning; or a list such as `3` or `2-3,6`.
    #[arg(long, default_value = "auto", value_name = "auto|off|LIST")]
    pub camera_cpus: CameraCpus,
    /// Register the port names even when a running port holds one (another service under the
    /// same --name): by default `careful serve` refuses, naming the holder. The other service
    /// goes on running, unreachable by name.
    #[arg(long)]
    pub take_over: bool,
    /// What to do about a source whose clock disagrees with this host's (each stream's offset is
    /// estimated from its envelopes and arrivals, shown in `status` and warned about either
    /// way). `off`: align by the envelopes as they come (for hosts on NTP, and for replays,
    /// which keep a recording's envelopes). `auto`: a stream off by more than
    /// --align-clock-bound-ms and up to 2 s is corrected by its estimate; one off by more
    /// (seconds or hours, YARP 3.5's Windows epoch) is aligned by arrival until `reset`.
    #[arg(long, default_value = "off", value_name = "off|auto")]
    pub align_clock: AlignClock,
    /// Most clock offset of a synchronised stream, ms: beyond it the stream is warned about
    /// (and corrected under --align-clock auto).
    #[arg(long, default_value_t = 50.0, value_name = "MS")]
    pub align_clock_bound_ms: f64,
}

/// `careful serve` parsed alone, for re-reading the command line after a configuration file.
#[derive(Parser, Debug)]
#[command(name = "careful serve", args_override_self = true)]
struct ServeCli {
    #[command(flatten)]
    args: ServeArgs,
}

/// A configuration file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{file}: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a configuration file.
    #[error("{file}: {source}")]
    Parse {
        /// The file.
        file: PathBuf,
        /// Where and why.
        source: yarp_proto::ini::IniError,
    },
    /// A key names no option.
    #[error("{file}: line {line}: {key:?} is not an option of careful serve (known: {known})")]
    UnknownKey {
        /// The file.
        file: PathBuf,
        /// The line.
        line: usize,
        /// The key, as the option it would be.
        key: String,
        /// The options there are.
        known: String,
    },
    /// A value does not fit its option.
    #[error("{file}: line {line}: {key}: {message}")]
    BadValue {
        /// The file.
        file: PathBuf,
        /// The line.
        line: usize,
        /// The option.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The options, file and command line together, do not parse.
    #[error("{0}")]
    Options(String),
}

/// The command-line words a configuration file stands for.
pub fn config_args(ini: &Ini, file: &Path) -> Result<Vec<OsString>, ConfigError> {
    let cmd = ServeCli::command();
    let mut out = Vec::new();
    for e in ini.effective() {
        let key = match &e.group {
            Some(g) => format!("{g}-{}", e.key),
            None => e.key.clone(),
        }
        .replace('_', "-");
        let bad = |message: String| ConfigError::BadValue {
            file: file.to_path_buf(),
            line: e.line,
            key: key.clone(),
            message,
        };
        let Some(arg) = cmd
            .get_arguments()
            .find(|a| a.get_long() == Some(key.as_str()))
        else {
            let known: Vec<String> = cmd
                .get_arguments()
                .filter_map(|a| a.get_long())
                .filter(|l| !matches!(*l, "help" | "from"))
                .map(|l| l.replace('-', "_"))
                .collect();
            return Err(ConfigError::UnknownKey {
                file: file.to_path_buf(),
                line: e.line,
                key: e.key.clone(),
                known: known.join(", "),
            });
        };
        if key == "from" {
            return Err(bad("a configuration file cannot name another one".into()));
        }
        if e.values.len() != 1 {
            return Err(bad(format!("expected one value, got {}", e.values.len())));
        }
        let value = &e.values[0];
        if arg.get_action().takes_values() {
            out.push(OsString::from(format!("--{key}")));
            out.push(OsString::from(value));
        } else {
            match value.to_ascii_lowercase().as_str() {
                "true" | "1" | "on" | "yes" => out.push(OsString::from(format!("--{key}"))),
                "false" | "0" | "off" | "no" => {}
                _ => return Err(bad(format!("{value:?}: expected true or false"))),
            }
        }
    }
    Ok(out)
}

/// The options in effect: the configuration file `--from` names (if any), overridden by the
/// command line `argv` (the words after `serve`).
pub fn resolve(args: ServeArgs, argv: &[OsString]) -> Result<ServeArgs, ConfigError> {
    let Some(file) = args.from.clone() else {
        return Ok(args);
    };
    let meta = std::fs::metadata(&file).map_err(|source| ConfigError::Read {
        file: file.clone(),
        source,
    })?;
    if meta.len() > MAX_INI_BYTES as u64 {
        return Err(ConfigError::Parse {
            file,
            source: yarp_proto::ini::IniError {
                line: 1,
                kind: yarp_proto::ini::IniErrorKind::TooLarge(meta.len() as usize),
            },
        });
    }
    let text = std::fs::read_to_string(&file).map_err(|source| ConfigError::Read {
        file: file.clone(),
        source,
    })?;
    let ini = Ini::parse(&text).map_err(|source| ConfigError::Parse {
        file: file.clone(),
        source,
    })?;
    let mut words = vec![OsString::from("careful serve")];
    words.extend(config_args(&ini, &file)?);
    words.extend(argv.iter().cloned());
    ServeCli::try_parse_from(words)
        .map(|c| c.args)
        .map_err(|e| ConfigError::Options(format!("{} with {}: {e}", "options", file.display())))
}

impl ServeArgs {
    /// The service's configuration.
    pub fn config(&self) -> anyhow::Result<ServeConfig> {
        let positive = |v: f64, what: &str| -> anyhow::Result<f64> {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                bail!("{what} {v}: expected a positive number")
            }
        };
        if !(self.align_lateness_ms.is_finite() && self.align_lateness_ms >= 0.0) {
            bail!(
                "--align-lateness-ms {}: expected 0 or more",
                self.align_lateness_ms
            );
        }
        let unsynchronised_ms = ClockConfig::default().unsynchronised_s * 1e3;
        if !(self.align_clock_bound_ms >= 0.0 && self.align_clock_bound_ms < unsynchronised_ms) {
            bail!(
                "--align-clock-bound-ms {}: expected 0 or more, below {unsynchronised_ms} (beyond \
                 that a clock is unsynchronised)",
                self.align_clock_bound_ms
            );
        }
        if !self.name.starts_with('/') {
            bail!("--name {:?}: a YARP port prefix starts with /", self.name);
        }
        Ok(ServeConfig {
            prefix: self.name.trim_end_matches('/').to_string(),
            align: AlignParams {
                lateness_s: self.align_lateness_ms / 1e3,
                silence_timeout_s: positive(self.align_silence_s, "--align-silence-s")?,
                max_buffered: self.align_max_buffered.max(1),
                jump_s: positive(self.align_jump_s, "--align-jump-s")?,
                decide_s: positive(self.align_decide_s, "--align-decide-s")?,
                ..AlignParams::default()
            },
            mocap: MocapParams::default(),
            camera: CameraParams::with_flow(self.flow),
            first_trial: self.first_trial,
            mocap_queue: self.mocap_queue.max(1),
            check_registration: Duration::from_secs_f64(positive(
                self.check_registration_s,
                "--check-registration-s",
            )?),
            cpus: cpus::plan(
                &cpus::for_flow(&self.camera_cpus, self.flow),
                &cpus::available()?,
            )
            .with_context(|| format!("--camera-cpus {}", self.camera_cpus))?,
            take_over: self.take_over,
            clock: ClockParams {
                mode: self.align_clock,
                config: ClockConfig {
                    synchronised_s: self.align_clock_bound_ms / 1e3,
                    ..ClockConfig::default()
                },
            },
        })
    }
}

/// The words after `serve` on this process's command line.
fn own_argv() -> Vec<OsString> {
    std::env::args_os()
        .skip(1)
        .skip_while(|a| a != "serve")
        .skip(1)
        .collect()
}

/// Runs `careful serve` until `quit`, SIGINT or SIGTERM.
pub fn run(args: ServeArgs) -> anyhow::Result<ExitCode> {
    let args = resolve(args, &own_argv())?;
    let config = args.config()?;
    let own = args.ip.as_deref().map(own_address).transpose()?;
    let models = crate::install::models_dir(&args.models);
    let engine = crate::service::engine::ModelEngine::load_for(&models, args.flow)
        .with_context(|| format!("loading the models in {}", models.display()))?;
    if let Some(plan) = &config.cpus {
        // Before the runtime starts, so its workers inherit the mask.
        cpus::pin_current_thread(&plan.rest).context("--camera-cpus")?;
        tracing::info!(
            "camera path on CPU {}, the rest on CPU {} (--camera-cpus)",
            cpus::list_text(&plan.camera),
            cpus::list_text(&plan.rest)
        );
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        // Watched from the start: a SIGTERM while the ports open (a lab script that gives up
        // early) must close and unregister them too, not kill the process by default.
        let signals = Signals::watch();
        let names = NameClient::locate().context(
            "finding the YARP name server (start one with `yarpserver` or `careful yarp server`, \
             or say where it is with `careful yarp name conf HOST PORT`)",
        )?;
        let names = match own {
            Some(wanted) => names.with_own_address(wanted),
            None => names,
        };
        let service = Service::start(
            config.clone(),
            names.clone(),
            Box::new(engine),
            crate::service::wire::encoder(),
            Some(crate::service::rpc::hook()),
        )
        .await?;
        tracing::info!(
            "serving on {} (name server {})",
            service.port_names().join(", "),
            names.addr()
        );
        let control = service.control();
        let connector = args.connect.then(|| {
            let pairs = [
                (args.source_mocap.clone(), ServicePort::Mocap),
                (args.source_camera.clone(), ServicePort::Camera),
                (args.source_keys.clone(), ServicePort::Keys),
            ]
            .map(|(src, p)| (src, p.name(&config.prefix)));
            tokio::spawn(connect_sources(names.clone(), pairs.to_vec()))
        });
        tokio::spawn(signals.quit_on_signal(control));
        service.wait().await;
        if let Some(c) = connector {
            c.abort();
        }
        tracing::info!("stopped");
        Ok(ExitCode::SUCCESS)
    })
}

/// SIGTERM and SIGINT, watched from when [`Signals::watch`] is called: one that comes earlier
/// than the task waiting for it is kept for it.
struct Signals(std::io::Result<(tokio::signal::unix::Signal, tokio::signal::unix::Signal)>);

impl Signals {
    fn watch() -> Signals {
        use tokio::signal::unix::{signal, SignalKind};
        Signals(
            signal(SignalKind::terminate())
                .and_then(|term| Ok((term, signal(SignalKind::interrupt())?))),
        )
    }

    /// Sends `quit` to the service at the first signal.
    async fn quit_on_signal(self, control: tokio::sync::mpsc::UnboundedSender<Control>) {
        let Ok((mut term, mut int)) = self.0 else {
            tracing::warn!(
                "cannot watch SIGINT/SIGTERM; stop the service with `quit` on its rpc port"
            );
            return;
        };
        tokio::select! {
            _ = term.recv() => tracing::info!("SIGTERM: closing the ports"),
            _ = int.recv() => tracing::info!("SIGINT: closing the ports"),
        }
        let _ = control.send(Control::Quit);
    }
}

/// What `--ip ADDRESS` asks the ports to register at, checked to be an address of this host
/// now rather than at the first registration.
fn own_address(ip: &str) -> anyhow::Result<yarp_proto::address::AddressWanted> {
    let wanted = yarp_proto::address::AddressWanted::new(Some(ip.to_string()), None);
    let own = yarp::addr::own_address(&wanted)?;
    tracing::info!("the ports register at {} ({}, --ip)", own.ip, own.interface);
    Ok(wanted)
}

/// Connects each source to its input once the source exists (checked every 2 s).
async fn connect_sources(names: NameClient, mut pending: Vec<(String, String)>) {
    let mut said = std::collections::HashSet::new();
    while !pending.is_empty() {
        let mut left = Vec::new();
        for (src, dst) in pending {
            match yarp::remote::connect(&names, &src, &dst, None).await {
                Ok(()) => tracing::info!("connected {src} -> {dst}"),
                Err(e) => {
                    if said.insert(src.clone()) {
                        tracing::info!(
                            "{src} -> {dst} not connected yet ({e}); retrying every 2 s"
                        );
                    }
                    left.push((src, dst));
                }
            }
        }
        pending = left;
        if !pending.is_empty() {
            tokio::time::sleep(Duration::from_secs(2)).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(words: &[&str]) -> ServeArgs {
        let mut all = vec!["careful serve"];
        all.extend(words);
        ServeCli::try_parse_from(all).unwrap().args
    }

    fn os(words: &[&str]) -> Vec<OsString> {
        words.iter().map(OsString::from).collect()
    }

    #[test]
    fn the_command_line_overrides_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("careful.ini");
        std::fs::write(
            &file,
            "# lab set-up\nname /lab/careful\nmodels /opt/models // shipped\nconnect true\n\
             first_trial 17\n[align]\nlateness_ms 25\n[source]\ncamera /icub/cam/right\n",
        )
        .unwrap();
        let f = file.to_str().unwrap();
        let argv = ["--from", f, "--name", "/other", "--align-lateness-ms", "5"];
        let args = resolve(parse(&argv), &os(&argv)).unwrap();
        assert_eq!(args.name, "/other");
        assert_eq!(args.models, PathBuf::from("/opt/models"));
        assert!(args.connect);
        assert_eq!(args.first_trial, Some(17));
        assert_eq!(args.align_lateness_ms, 5.0);
        assert_eq!(args.source_camera, "/icub/cam/right");
        assert_eq!(args.source_mocap, ports::MOCAP_PORT);
        // Without the overrides the file's values hold.
        let argv = ["--from", f];
        let args = resolve(parse(&argv), &os(&argv)).unwrap();
        assert_eq!(args.name, "/lab/careful");
        assert_eq!(args.align_lateness_ms, 25.0);
    }

    #[test]
    fn a_bad_file_names_the_file_the_line_and_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("bad.ini");
        let check = |text: &str, want: &[&str]| {
            std::fs::write(&file, text).unwrap();
            let f = file.to_str().unwrap();
            let argv = ["--from", f];
            let e = resolve(parse(&argv), &os(&argv)).unwrap_err().to_string();
            for w in want {
                assert!(e.contains(w), "{e:?} lacks {w:?}");
            }
        };
        check(
            "name /x\nspeed 3\n",
            &["bad.ini", "line 2", "\"speed\"", "first_trial"],
        );
        check("connect maybe\n", &["line 1", "connect", "true or false"]);
        check("first_trial seventeen\n", &["bad.ini", "first-trial"]);
        check("models \"open\n", &["bad.ini", "line 1", "not closed"]);
        check("name /a /b\n", &["line 1", "one value"]);
        let missing = dir.path().join("absent.ini");
        let argv = ["--from", missing.to_str().unwrap()];
        let e = resolve(parse(&argv), &os(&argv)).unwrap_err().to_string();
        assert!(e.contains("absent.ini"), "{e}");
    }

    #[test]
    fn camera_cpus_default_to_auto_and_are_checked_against_the_machine() {
        assert_eq!(parse(&[]).camera_cpus, CameraCpus::Auto);
        assert_eq!(
            parse(&["--camera-cpus", "off"]).config().unwrap().cpus,
            None
        );
        let e = parse(&["--camera-cpus", "1000-1003"]).config().unwrap_err();
        let e = format!("{e:#}");
        assert!(
            e.contains("--camera-cpus 1000-1003") && e.contains("not one this process may use"),
            "{e}"
        );
        let e = ServeCli::try_parse_from(["careful serve", "--camera-cpus", "two"]).unwrap_err();
        assert!(e.to_string().contains("auto, off or a CPU list"), "{e}");
    }

    #[test]
    fn auto_pins_the_camera_path_for_farneback_flow_only() {
        let available = cpus::available().unwrap();
        let farneback = parse(&[]).config().unwrap();
        assert_eq!(farneback.cpus.is_some(), available.len() >= 2);
        assert_eq!(parse(&["--flow", "dis"]).config().unwrap().cpus, None);
        // A list is a list, whatever the flow.
        let last = available.last().unwrap().to_string();
        if available.len() >= 2 {
            let listed = parse(&["--flow", "dis", "--camera-cpus", &last])
                .config()
                .unwrap();
            assert_eq!(listed.cpus.unwrap().camera, [*available.last().unwrap()]);
        }
    }

    #[test]
    fn align_clock_defaults_to_off_and_its_bound_is_checked() {
        let config = parse(&[]).config().unwrap();
        assert_eq!(config.clock.mode, AlignClock::Off);
        assert_eq!(config.clock.config.synchronised_s, 0.05);
        let auto = parse(&["--align-clock", "auto", "--align-clock-bound-ms", "20"])
            .config()
            .unwrap();
        assert_eq!(auto.clock.mode, AlignClock::Auto);
        assert!((auto.clock.config.synchronised_s - 0.02).abs() < 1e-12);
        for bad in ["-1", "2000", "NaN"] {
            let flag = format!("--align-clock-bound-ms={bad}");
            let e = parse(&[&flag]).config().unwrap_err();
            assert!(e.to_string().contains("--align-clock-bound-ms"), "{e}");
        }
        let refused = ServeCli::try_parse_from(["serve", "--align-clock", "on"]).unwrap_err();
        assert!(
            refused.to_string().contains("expected off or auto"),
            "{refused}"
        );
    }

    #[test]
    fn the_flow_defaults_to_farneback_and_reaches_the_camera_path() {
        let config = parse(&[]).config().unwrap();
        assert_eq!(config.camera.flow.method, FlowMethod::Farneback);
        let config = parse(&["--flow", "dis"]).config().unwrap();
        assert_eq!(config.camera.flow.method, FlowMethod::Dis);
        let e = ServeCli::try_parse_from(["careful serve", "--flow", "horn"]).unwrap_err();
        assert!(e.to_string().contains("farneback or dis"), "{e}");
    }

    #[test]
    fn every_option_can_come_from_a_file() {
        // Each long option but --help/--from maps back from its ini key.
        let cmd = ServeCli::command();
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("all.ini");
        for a in cmd.get_arguments() {
            let Some(long) = a.get_long() else { continue };
            if matches!(long, "help" | "from") {
                continue;
            }
            let value = if a.get_action().takes_values() {
                if long.starts_with("source") || long == "name" {
                    "/p"
                } else if long == "flow" {
                    "dis"
                } else if long == "align-clock" {
                    "auto"
                } else {
                    "3"
                }
            } else {
                "true"
            };
            std::fs::write(&file, format!("{} {value}\n", long.replace('-', "_"))).unwrap();
            let f = file.to_str().unwrap();
            let argv = ["--from", f];
            let got = resolve(parse(&argv), &os(&argv));
            assert!(got.is_ok(), "{long}: {got:?}");
            assert_ne!(got.unwrap(), parse(&argv), "{long} had no effect");
        }
    }
}
