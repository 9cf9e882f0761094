//! The RPC port, `/careful/rpc`: what a person types into `yarp rpc /careful/rpc`, and the calls
//! of `proto/careful.thrift`'s `CarefulService` as its generated C++ client sends them.
//!
//! The decision is one pure function, [`answer`]; [`hook`] is the thin shell that opens the port
//! for [`super::serve::Service::start`].
//!
//! Two kinds of caller, one port:
//! - a person (`yarp rpc`): `help` answers `[many] ("*** Available commands:" …)`, the shape
//!   `yarp rpc` builds its tab completion from; `status` and `models` answer `[many] "line" …`,
//!   which `yarp rpc` prints one line each; `quit` (also `exit`, `bye`) answers `[bye]`, as
//!   RFModules do;
//! - the generated client: it reads the reply of `list<string> get_status()` as one nested list
//!   of strings, so `get_status` and `get_models` answer `(("line" …))` (a `[many]` reply would
//!   not decode: the client would read the vocab as the list). `reset` answers `[ok]` and `quit`
//!   `[bye]`, which the generated client reads as the bool `true`, so those words serve both.
//!
//! Words are matched as the generated server does: the leading words joined with `_` until a
//! call matches, so `get_status`, `get status` and `[get] "status"` are the same call.

use super::status::{KeyStatus, RunStatus, Status, StreamStatus};
use std::sync::{Arc, Mutex};
use tokio::sync::mpsc;
use yarp::http::{Request, Response};
use yarp::nameclient::NameClient;
use yarp::port::PortOptions;
use yarp::remote::PortError;
use yarp::rpc::RpcServer;
use yarp_proto::bottle::{Bottle, Value, Vocab};

/// Commands that reach the service from its RPC port or the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// Start over as if just started (a new run): the aligners, the trial counts, the paths,
    /// the answers and the run's counters; the ports and their connections stay.
    Reset,
    /// Close the ports and stop.
    Quit,
}

/// The RPC port: given its name, the name client, the shared status and the control sender, it
/// opens the port ([`hook`] is the one that answers with [`answer`]).
pub type RpcHook = Box<
    dyn FnOnce(
            String,
            NameClient,
            Arc<Mutex<Status>>,
            mpsc::UnboundedSender<Control>,
        ) -> std::pin::Pin<
            Box<dyn std::future::Future<Output = Result<yarp::rpc::RpcServer, PortError>> + Send>,
        > + Send,
>;

/// A call the port answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Call {
    Help,
    Status,
    Models,
    GetStatus,
    GetModels,
    Reset,
    Quit,
}

/// The words, their call and their `help NAME` lines; the order is `help`'s list.
const CALLS: [(&str, Call, &[&str]); 9] = [
    (
        "get_status",
        Call::GetStatus,
        &[
            "std::vector<std::string> get_status()",
            "The service's state, one line per entry (as `status`), for the generated client.",
        ],
    ),
    (
        "get_models",
        Call::GetModels,
        &[
            "std::vector<std::string> get_models()",
            "One line per loaded model (as `models`), for the generated client.",
        ],
    ),
    (
        "reset",
        Call::Reset,
        &[
            "bool reset()",
            "Starts over as if just started: the aligners, the trial count (key presses count",
            "from 0 again), the paths, the answers and this run's counters; the ports and",
            "their connections stay. A trial under way is answered skipped. Replies [ok].",
        ],
    ),
    (
        "quit",
        Call::Quit,
        &[
            "bool quit()",
            "Closes the ports and stops the service; replies [bye] (also: exit, bye).",
        ],
    ),
    (
        "status",
        Call::Status,
        &[
            "status",
            "The run (its number, why it began, the runs so far), the input streams (messages,",
            "rate, late, dropped, duplicated, behind the run, undecodable, absences, re-timing),",
            "what the key presses did (trials started, and those that started none, by reason),",
            "trials, answers published, latency, loaded models, the last answers; one line each.",
        ],
    ),
    (
        "models",
        Call::Models,
        &[
            "models",
            "One line per loaded model: name, task, source, kind, scores.",
        ],
    ),
    (
        "help",
        Call::Help,
        &[
            "help [NAME]",
            "The list of commands, or the description of one.",
        ],
    ),
    ("exit", Call::Quit, &["exit", "As quit."]),
    ("bye", Call::Quit, &["bye", "As quit."]),
];

/// The commands `help` lists (the aliases of `quit` left out, as they complete to nothing new).
const LISTED: usize = 7;

fn vocab(s: &str) -> Value {
    Value::Vocab(Vocab::new(s))
}

fn many(lines: impl IntoIterator<Item = String>) -> Bottle {
    std::iter::once(vocab("many"))
        .chain(lines.into_iter().map(Value::String))
        .collect()
}

fn nested(lines: impl IntoIterator<Item = String>) -> Bottle {
    Bottle::new().with(lines.into_iter().map(Value::String).collect::<Bottle>())
}

/// A word of the request: a string or a vocab (as the generated server's `readTag` takes).
fn word(v: &Value) -> Option<String> {
    match v {
        Value::String(s) => Some(s.clone()),
        Value::Vocab(v) => Some(v.as_string()),
        _ => None,
    }
}

/// Finds the call: the leading words joined with `_`, one more at a time, until one matches.
fn find(request: &Bottle) -> Option<(Call, &'static str, usize)> {
    let mut tag = String::new();
    // No call is more than two words; a request of many words is not read further.
    for (i, v) in request.iter().take(4).enumerate() {
        let w = word(v)?;
        if i > 0 {
            tag.push('_');
        }
        tag.push_str(&w);
        if let Some((name, call, _)) = CALLS.iter().find(|(n, _, _)| *n == tag) {
            return Some((*call, name, i + 1));
        }
    }
    None
}

fn unknown(what: &str) -> Bottle {
    let names: Vec<&str> = CALLS[..LISTED].iter().map(|(n, _, _)| *n).collect();
    Bottle::new().with(vocab("fail")).with(format!(
        "unknown command {what}; the commands are: {} (type `help NAME` for one)",
        names.join(", ")
    ))
}

/// The reply to one request at `now` (Unix seconds), and the command it gives the service, if
/// any.
pub fn answer(request: &Bottle, status: &Status, now: f64) -> (Bottle, Option<Control>) {
    let Some((call, _, used)) = find(request) else {
        let what = match request.get(0) {
            None => "(an empty request)".to_string(),
            Some(v) => {
                let w = word(v).unwrap_or_else(|| v.to_string());
                // Echo a bounded part of what came.
                match w.char_indices().nth(64) {
                    Some((cut, _)) => format!("\"{}…\"", &w[..cut]),
                    None => format!("\"{w}\""),
                }
            }
        };
        return (unknown(&what), None);
    };
    match call {
        Call::Help => {
            // `--all` is what the generated server takes for "every command".
            let name = request.get(used).and_then(word).filter(|n| n != "--all");
            let lines: Vec<String> = match name {
                None => std::iter::once("*** Available commands:".to_string())
                    .chain(CALLS[..LISTED].iter().map(|(n, _, _)| n.to_string()))
                    .collect(),
                Some(name) => match CALLS.iter().find(|(n, _, _)| *n == name) {
                    Some((_, _, doc)) => doc.iter().map(|l| l.to_string()).collect(),
                    None => {
                        return (unknown(&format!("\"{name}\"")), None);
                    }
                },
            };
            (
                Bottle::new()
                    .with(vocab("many"))
                    .with(lines.into_iter().map(Value::String).collect::<Bottle>()),
                None,
            )
        }
        Call::Status => (many(status_lines(status, now)), None),
        Call::GetStatus => (nested(status_lines(status, now)), None),
        Call::Models => (
            many(if status.models.is_empty() {
                vec!["no models loaded".to_string()]
            } else {
                status.models.clone()
            }),
            None,
        ),
        Call::GetModels => (nested(status.models.clone()), None),
        Call::Reset => (Bottle::new().with(vocab("ok")), Some(Control::Reset)),
        Call::Quit => (Bottle::new().with(vocab("bye")), Some(Control::Quit)),
    }
}

const STREAMS: [&str; 3] = ["key presses", "MoCap", "camera"];

fn ms(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.1}")
    } else {
        "-".to_string()
    }
}

/// The run's line: its number, when and why it began, the runs so far.
fn run_line(r: &RunStatus, now: f64) -> String {
    let ago = if r.began > 0.0 && now >= r.began {
        format!(", began {:.1} s ago", now - r.began)
    } else {
        String::new()
    };
    let cause = if r.cause.is_empty() {
        String::new()
    } else {
        format!(": {}", r.cause)
    };
    format!(
        "run {}{ago}{cause}; new runs since the start {} ({} the input went back in time, {} \
         reset), streams re-timed {}",
        r.number,
        r.went_back + r.resets,
        r.went_back,
        r.resets,
        r.clock_changes
    )
}

/// One input stream's line (`i`: 0 keys, 1 MoCap, 2 camera).
fn stream_line(i: usize, s: &StreamStatus, k: &KeyStatus) -> String {
    let port = if s.port.is_empty() { "-" } else { &s.port };
    let presence = match (i, s.received) {
        (_, 0) => "no messages yet".to_string(),
        // Key presses come when a person presses: they have no presence to lose.
        (0, _) => format!("{:.2} Hz", s.rate_hz),
        _ => format!(
            "{:.1} Hz, {}",
            s.rate_hz,
            if s.present { "present" } else { "absent" }
        ),
    };
    let retimed = if s.clock_changes > 0 {
        format!(
            "; its clock changed alone {} time(s), re-timed by {:+.3} s",
            s.clock_changes, s.offset_s
        )
    } else {
        String::new()
    };
    let image = match (i, s.image_size) {
        (2, Some((w, h))) => format!(
            ", {w}x{h} images, thinned to the models' rate {}",
            s.thinned
        ),
        _ => String::new(),
    };
    let what = if i == 0 {
        format!(
            "started a trial {} (late, applied at their stamp {}, of which too late for it {}); \
             started none {} (duplicate {}, behind the run {}, of the run before {}, dropped \
             while held {})",
            k.started,
            k.applied_late,
            k.too_late,
            k.not_started(),
            k.duplicate,
            k.behind_run,
            k.earlier_run,
            k.dropped_held
        )
    } else {
        format!(
            "late {}, dropped {}, duplicated {}, behind the run {}, undecodable {}, absences {}",
            s.late, s.dropped, s.duplicates, s.behind_run, s.undecodable, s.absences
        )
    };
    format!(
        "{} {port}: {} messages, {presence}{image}; {what}{retimed}",
        STREAMS[i], s.received
    )
}

/// "early answers N: MoCap n (careful c, heavy h), flow …, fused …".
fn early_line(early: &[[u64; 2]; 3]) -> String {
    let total: u64 = early.iter().flatten().sum();
    let per = ["MoCap", "flow", "fused"]
        .iter()
        .zip(early)
        .map(|(name, [c, h])| format!("{name} {} (careful {c}, heavy {h})", c + h))
        .collect::<Vec<_>>()
        .join(", ");
    format!("early answers {total}: {per}")
}

/// `status`'s lines at `now` (Unix seconds).
pub fn status_lines(st: &Status, now: f64) -> Vec<String> {
    let mut lines = vec![
        run_line(&st.run, now),
        format!(
            "trials {}, answers published {}, stale partials dropped {}, partial requests coalesced {}",
            st.trials, st.published, st.stale, st.coalesced
        ),
        early_line(&st.early),
    ];
    for (i, s) in st.streams.iter().enumerate() {
        lines.push(stream_line(i, s, &st.keys));
    }
    lines.push(format!(
        "debug images drawn {} (only while debug/image:o has a reader)",
        st.debug_images
    ));
    lines.extend(super::clocks::status_lines(st, STREAMS));
    // Sorted once each (the lock on the status is held while this runs).
    let sorted = |v: &std::collections::VecDeque<f64>| {
        let mut v: Vec<f64> = v.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let (latency, inference) = (sorted(&st.latencies_ms), sorted(&st.inference_ms));
    let q = |v: &[f64], p| ms(crate::segment::compare::quantile(v, p));
    lines.push(format!(
        "latency ms over the last {} answers: median {}, 95th percentile {}, max {}; \
         inference median {}",
        latency.len(),
        q(&latency, 0.5),
        q(&latency, 0.95),
        q(&latency, 1.0),
        q(&inference, 0.5),
    ));
    lines.push(format!("models loaded: {}", st.models.len()));
    lines.extend(st.models.iter().map(|m| format!("  {m}")));
    if st.last.is_empty() {
        lines.push("no answers yet".to_string());
    }
    lines.extend(st.last.iter().map(|(k, v)| format!("last {k}: {v}")));
    lines
}

/// The RPC hook for [`super::serve::Service::start`]: opens the port and answers with
/// [`answer`], sending the commands to the service.
pub fn hook() -> RpcHook {
    Box::new(|name, names, status, control| {
        Box::pin(async move {
            // Answering takes microseconds (a lock and some formatting): inline, no thread hop.
            let page_status = status.clone();
            let port =
                RpcServer::open_inline(&name, &names, PortOptions::default(), move |request| {
                    let now = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0.0, |d| d.as_secs_f64());
                    let (reply, command) = {
                        let st = status.lock().unwrap_or_else(|e| e.into_inner());
                        answer(&request, &st, now)
                    };
                    if let Some(c) = command {
                        let _ = control.send(c);
                    }
                    reply
                })
                .await?;
            port.set_http_handler(Arc::new(move |r| live_page(r, &page_status)));
            Ok(port)
        })
    })
}

/// The live page on the rpc port: `GET /` is the page ([`super::live::PAGE`]), `GET /state` its
/// data as JSON; the rest (`/?format=json`, the port's index) is left to the port.
pub fn live_page(request: &Request, status: &Mutex<Status>) -> Option<Response> {
    if request.method != "GET" {
        return None;
    }
    match request.path().as_str() {
        "/" if !request.wants_json() => Some(Response::html(super::live::PAGE)),
        "/state" => {
            let st = status.lock().unwrap_or_else(|e| e.into_inner());
            let mut page = st.live.to_json();
            page["run"] = st.run.number.into();
            page["trials_started"] = st.trials.into();
            page["published"] = st.published.into();
            page["streams"] = st
                .streams
                .iter()
                .map(|s| {
                    serde_json::json!({
                        "port": s.port,
                        "received": s.received,
                        "rate_hz": s.rate_hz,
                        "present": s.present,
                    })
                })
                .collect();
            Some(Response::json(page.to_string()))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use yarp_proto::bottle::Bottle;

    // YARP's own Bottle (3.5) writing each reply from its text form (tests/cpp/thrift_peer.cpp
    // `vectors`; proto/vectors/README.md).
    const HELP: &[u8] = include_bytes!("../../proto/vectors/rpc_help.bin");
    const HELP_RESET: &[u8] = include_bytes!("../../proto/vectors/rpc_help_reset.bin");
    const OK: &[u8] = include_bytes!("../../proto/vectors/rpc_ok.bin");
    const BYE: &[u8] = include_bytes!("../../proto/vectors/rpc_bye.bin");
    const GET_MODELS: &[u8] = include_bytes!("../../proto/vectors/rpc_get_models.bin");
    const MODELS: &[u8] = include_bytes!("../../proto/vectors/rpc_models.bin");
    const UNKNOWN: &[u8] = include_bytes!("../../proto/vectors/rpc_unknown.bin");

    const NOW: f64 = 1_700_000_100.0;

    fn status() -> Status {
        Status {
            models: vec!["careful mocap lstm".into(), "heavy mocap svm".into()],
            ..Status::default()
        }
    }

    fn ask(text: &str) -> (Vec<u8>, Option<Control>) {
        let (reply, control) = answer(&Bottle::parse_text(text), &status(), NOW);
        (reply.to_bytes(), control)
    }

    #[test]
    fn help_lists_the_commands_as_yarp_rpc_completes_them() {
        assert_eq!(ask("help"), (HELP.to_vec(), None));
        assert_eq!(ask("[help]"), (HELP.to_vec(), None));
        assert_eq!(ask("help --all"), (HELP.to_vec(), None));
        assert_eq!(ask("help reset"), (HELP_RESET.to_vec(), None));
    }

    #[test]
    fn reset_and_quit_reply_and_command_the_service() {
        assert_eq!(ask("reset"), (OK.to_vec(), Some(Control::Reset)));
        for q in ["quit", "[quit]", "exit", "bye", "[bye]"] {
            assert_eq!(ask(q), (BYE.to_vec(), Some(Control::Quit)), "{q}");
        }
    }

    #[test]
    fn the_thrift_calls_are_reached_in_every_spelling() {
        // As the generated client sends it ([get] "models"), as a person types it, joined.
        for q in [
            "[get] \"models\"",
            "get models",
            "get_models",
            "[get] models extra",
        ] {
            assert_eq!(ask(q), (GET_MODELS.to_vec(), None), "{q}");
        }
        let (reply, _) = answer(&Bottle::parse_text("[get] status"), &status(), NOW);
        let Some(lines) = reply.get(0).and_then(Value::as_list) else {
            panic!("get_status answers one list: {reply}");
        };
        assert_eq!(reply.len(), 1);
        let lines: Vec<&str> = lines.iter().filter_map(Value::as_str).collect();
        assert_eq!(lines, status_lines(&status(), NOW));
    }

    #[test]
    fn models_and_status_answer_lines_for_people() {
        assert_eq!(ask("models"), (MODELS.to_vec(), None));
        let (reply, control) = answer(&Bottle::parse_text("status"), &status(), NOW);
        assert_eq!(control, None);
        assert_eq!(reply.get(0), Some(&vocab("many")));
        let lines: Vec<&str> = reply.iter().skip(1).filter_map(Value::as_str).collect();
        assert_eq!(lines.len(), reply.len() - 1);
        assert_eq!(lines, status_lines(&status(), NOW));
        let (none, _) = answer(&Bottle::parse_text("models"), &Status::default(), NOW);
        assert_eq!(none.to_text(), "[many] \"no models loaded\"");
    }

    #[test]
    fn unknown_commands_get_a_fail_naming_them_and_the_known_ones() {
        assert_eq!(ask("jump"), (UNKNOWN.to_vec(), None));
        assert_eq!(ask("jump 3 4").0, UNKNOWN.to_vec());
        let (empty, control) = answer(&Bottle::new(), &status(), NOW);
        assert_eq!(control, None);
        assert!(empty
            .to_text()
            .starts_with("[fail] \"unknown command (an empty request);"));
        let (num, _) = answer(&Bottle::parse_text("42"), &status(), NOW);
        assert!(
            num.to_text().contains("unknown command \\\"42\\\""),
            "{num}"
        );
        let long = "x".repeat(1000);
        let (reply, _) = answer(&Bottle::new().with(long.as_str()), &status(), NOW);
        assert!(
            reply
                .to_text()
                .contains(&format!("\\\"{}…\\\"", &long[..64])),
            "{reply}"
        );
        let (help, _) = answer(&Bottle::parse_text("help jump"), &status(), NOW);
        assert_eq!(help.to_bytes(), UNKNOWN);
    }

    #[test]
    fn status_lines_say_what_the_run_the_streams_and_answers_did() {
        let mut st = status();
        st.run = RunStatus {
            number: 3,
            began: NOW - 12.5,
            cause: "the input went back in time (/careful/mocap:i by 131.42 s)".into(),
            went_back: 1,
            resets: 1,
            clock_changes: 0,
        };
        st.trials = 4;
        st.published = 17;
        st.early = [[3, 0], [1, 0], [2, 1]];
        st.keys.started = 4;
        st.keys.applied_late = 1;
        st.keys.duplicate = 2;
        st.keys.behind_run = 3;
        st.streams[0].port = "/careful/keys:i".into();
        st.streams[0].received = 9;
        st.streams[0].rate_hz = 0.25;
        st.streams[1].port = "/careful/mocap:i".into();
        st.streams[1].received = 1200;
        st.streams[1].rate_hz = 100.04;
        st.streams[1].present = true;
        st.streams[1].late = 2;
        st.streams[1].behind_run = 5;
        st.streams[1].clock_changes = 1;
        st.streams[1].offset_s = 2.0004;
        st.streams[2].port = "/careful/camera:i".into();
        st.streams[2].received = 10;
        st.streams[2].dropped = 3;
        st.streams[2].absences = 1;
        st.latencies_ms.extend([4.0, 2.0, 6.0]);
        st.inference_ms.extend([1.0, 1.5, 2.0]);
        st.last.insert(
            "mocap final".into(),
            "run 3 trial 3 p_careful 0.930 p_heavy 0.120".into(),
        );
        assert_eq!(
            status_lines(&st, NOW),
            [
                "run 3, began 12.5 s ago: the input went back in time (/careful/mocap:i by 131.42 s); new runs since the start 2 (1 the input went back in time, 1 reset), streams re-timed 0",
                "trials 4, answers published 17, stale partials dropped 0, partial requests coalesced 0",
                "early answers 7: MoCap 3 (careful 3, heavy 0), flow 1 (careful 1, heavy 0), fused 3 (careful 2, heavy 1)",
                "key presses /careful/keys:i: 9 messages, 0.25 Hz; started a trial 4 (late, applied at their stamp 1, of which too late for it 0); started none 5 (duplicate 2, behind the run 3, of the run before 0, dropped while held 0)",
                "MoCap /careful/mocap:i: 1200 messages, 100.0 Hz, present; late 2, dropped 0, duplicated 0, behind the run 5, undecodable 0, absences 0; its clock changed alone 1 time(s), re-timed by +2.000 s",
                "camera /careful/camera:i: 10 messages, 0.0 Hz, absent; late 0, dropped 3, duplicated 0, behind the run 0, undecodable 0, absences 1",
                "debug images drawn 0 (only while debug/image:o has a reader)",
                "latency ms over the last 3 answers: median 4.0, 95th percentile 5.8, max 6.0; inference median 1.5",
                "models loaded: 2",
                "  careful mocap lstm",
                "  heavy mocap svm",
                "last mocap final: run 3 trial 3 p_careful 0.930 p_heavy 0.120",
            ]
        );
        let empty = status_lines(&Status::default(), NOW);
        assert!(empty.contains(&"no answers yet".to_string()), "{empty:?}");
        assert!(
            empty
                .iter()
                .any(|l| l.contains("median -, 95th percentile -")),
            "{empty:?}"
        );
        assert!(
            empty[0].starts_with("run 0; new runs since the start 0"),
            "{empty:?}"
        );
    }
}
