//! `careful eval online` end to end, short: the binary on a name server of the test's own (found
//! through the conf file), one unseen subject, a few trials, a fast replay. The test taps the
//! service's prediction port itself (`--tap`), recounts from those answers and the session's truth,
//! and holds the report to its recount.

use careful::service::answers::{AnswerSource, Stage, Task};
use careful::service::wire::Prediction;
use careful::session::format::SessionFile;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::conf::{ConfEnv, ServerAddress};

const TRIALS: std::ops::RangeInclusive<u32> = 17..=22;

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

/// The cells of the report's row for MoCap and `task` in the table whose header starts `header`.
fn row(report: &str, header: &str, task: &str) -> Vec<String> {
    let table = report
        .split("\n\n")
        .find(|t| t.starts_with(header))
        .unwrap_or_else(|| panic!("no table {header:?} in\n{report}"));
    let line = table
        .lines()
        .find(|l| l.starts_with(&format!("| MoCap | {task} |")))
        .unwrap_or_else(|| panic!("no MoCap {task} row in\n{table}"));
    line.trim_matches('|')
        .split('|')
        .map(|c| c.trim().to_string())
        .collect()
}

fn share(right: usize, n: usize) -> String {
    if n == 0 {
        "–".into()
    } else {
        format!("{:.1} % ({right}/{n})", 100.0 * right as f64 / n as f64)
    }
}

#[test]
fn the_report_agrees_with_the_answers_on_the_port() {
    let dir = tempfile::tempdir().unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let server = rt.block_on(NameServer::bind("127.0.0.1:0")).unwrap();
    let addr = server.local_addr();
    let home = dir.path().join("yarp");
    let env = ConfEnv::with_config_home(&home);
    yarp::conf::write_conf(
        &env.conf_path("/root"),
        &ServerAddress {
            host: addr.ip().to_string(),
            port: addr.port(),
            mode: "yarp".into(),
        },
    )
    .unwrap();
    let names = NameClient::new(addr.ip().to_string(), addr.port());
    let opts = PortOptions {
        reader_queue: 1 << 16,
        input_policy: InputPolicy::Fifo { bound: 1 << 16 },
        ..PortOptions::default()
    };
    let tap = rt
        .block_on(InputPort::open("/test/eval/answers:i", &names, opts))
        .unwrap();
    let keep = dir.path().join("sessions");
    let report_path = dir.path().join("online.md");
    let trials = format!("{}-{}", TRIALS.start(), TRIALS.end());
    let mut child = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["eval", "online", "--subjects", "1", "--seed", "16"])
        .args(["--trials", &trials, "--speed", "8", "--tap", tap.name()])
        .arg("--models")
        .arg(models_dir())
        .arg("--keep")
        .arg(&keep)
        .arg("--out")
        .arg(&report_path)
        .env("YARP_CONFIG_HOME", &home)
        .env_remove("YARP_NAMESPACE")
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("run careful eval online");
    // Read until the command has ended and the port is quiet (the last answers may still be in
    // the socket when it exits).
    let mut answers = Vec::new();
    let status = loop {
        while let Some(d) = rt.block_on(tap.read_timeout(Duration::from_millis(500))) {
            answers.push(Prediction::from_bottle(&d.bottle().unwrap()).unwrap());
        }
        if let Some(status) = child.try_wait().unwrap() {
            while let Some(d) = rt.block_on(tap.read_timeout(Duration::from_secs(2))) {
                answers.push(Prediction::from_bottle(&d.bottle().unwrap()).unwrap());
            }
            break status;
        }
    };
    assert!(status.success(), "careful eval online failed: {status}");
    let report = std::fs::read_to_string(&report_path).unwrap();
    assert!(
        dir.path().join("online-answers.svg").exists(),
        "no plot beside the report"
    );

    let session = SessionFile::read(&careful::synth::subject_dir(&keep, 1)).unwrap();
    assert!(session.labels_known);
    let truth: BTreeMap<i32, ([bool; 2], f64, f64)> = session
        .trials
        .iter()
        .map(|e| {
            let t = e.truth.expect("a synthetic trial has its truth");
            let trial = e.clone();
            (
                e.trial as i32,
                (
                    [trial.careful(), trial.heavy()],
                    t.transport_start_5pc,
                    t.transport_end_5pc,
                ),
            )
        })
        .collect();
    let numbers: Vec<i32> = TRIALS.map(|n| n as i32).collect();
    assert_eq!(truth.keys().copied().collect::<Vec<_>>(), numbers);
    assert!(!answers.is_empty());
    // The session's last key press opens one trial more; the run's end (the `reset` after the
    // subject) answers it `skipped`, and the report leaves it out. Nothing else is off the session.
    let after = *TRIALS.end() as i32 + 1;
    let (answers, beyond): (Vec<Prediction>, Vec<Prediction>) = answers
        .into_iter()
        .partition(|a| truth.contains_key(&a.protocol_trial));
    assert!(
        beyond
            .iter()
            .all(|a| a.protocol_trial == after && a.stage == Stage::Skipped),
        "answers off the session: {beyond:?}"
    );
    assert!(beyond.len() <= 1, "{beyond:?}");
    for a in &answers {
        assert_eq!(a.source, AnswerSource::Mocap, "no camera: {a:?}");
    }
    // Every replayed trial: exactly one final (or skipped) answer.
    for n in &numbers {
        let ends = answers
            .iter()
            .filter(|a| a.protocol_trial == *n)
            .filter(|a| matches!(a.stage, Stage::Final | Stage::Skipped))
            .count();
        assert_eq!(ends, 1, "trial {n}: {ends} final or skipped answers");
    }
    let finals = answers.iter().filter(|a| a.stage == Stage::Final).count();
    assert!(
        finals * 2 >= numbers.len(),
        "only {finals} of {} trials got a final",
        numbers.len()
    );

    for (t, task) in Task::ALL.into_iter().enumerate() {
        let name = task.to_string();
        let p = |a: &Prediction| if t == 0 { a.p_careful } else { a.p_heavy };
        let right = |a: &Prediction| (p(a) >= 0.5) == truth[&a.protocol_trial].0[t];
        // Finals.
        let fin: Vec<&Prediction> = answers.iter().filter(|a| a.stage == Stage::Final).collect();
        let fin_right = fin.iter().filter(|a| right(a)).count();
        let cells = row(&report, "| source | task | final accuracy", &name);
        assert_eq!(cells[2], share(fin_right, fin.len()), "{name} finals");
        // Partials at confidence ≥ 0.9: how many, and the share wrong.
        let sure: Vec<&Prediction> = answers
            .iter()
            .filter(|a| a.stage == Stage::Partial && (0.0..=1.0).contains(&p(a)))
            .filter(|a| p(a).max(1.0 - p(a)) >= 0.9)
            .collect();
        let sure_wrong = sure.iter().filter(|a| !right(a)).count();
        let expect = if sure.is_empty() {
            "– (none)".to_string()
        } else {
            format!(
                "{:.1} % of {}",
                100.0 * sure_wrong as f64 / sure.len() as f64,
                sure.len()
            )
        };
        assert_eq!(cells[4], expect, "{name} partials ≥ 0.9");
        // Early answers: at most one per trial (and task: this source only), and the report's
        // count, share and precision.
        let early: Vec<&Prediction> = answers
            .iter()
            .filter(|a| a.stage == Stage::Early && a.task == Some(task))
            .collect();
        let mut per_trial = BTreeMap::<i32, usize>::new();
        for a in &early {
            *per_trial.entry(a.protocol_trial).or_default() += 1;
        }
        assert!(
            per_trial.values().all(|&c| c == 1),
            "{name}: more than one early answer in a trial: {per_trial:?}"
        );
        for a in &early {
            let (_, start, end) = truth[&a.protocol_trial];
            assert!(
                a.last_sample > start - 1.0 && a.last_sample < end + 1.0,
                "{name}: an early answer far from its transport: {a:?}"
            );
        }
        let early_right = early.iter().filter(|a| right(a)).count();
        let cells = row(&report, "| source | task | answered early", &name);
        let share_cell = format!(
            "{:.1} % ({} of {})",
            100.0 * early.len() as f64 / numbers.len() as f64,
            early.len(),
            numbers.len()
        );
        assert_eq!(cells[2], share_cell, "{name} early share");
        assert_eq!(
            cells[3],
            share(early_right, early.len()),
            "{name} precision"
        );
    }
    assert!(
        report.contains("Early answers beyond the first of a trial, task and source: 0."),
        "{report}"
    );
    rt.block_on(tap.close()).unwrap();
    rt.block_on(server.shutdown());
}
