//! Reading a synthetic session's MoCap stream, the old way and the new way in the same run, and
//! what the files weigh.
//!
//! The session is subject 1 of `careful synth --seed 1` (all 80 trials, ~50 000 frames of 60
//! values). `careful synth` now writes shortest round-trip floats; the old file is the same
//! frames written as it used to be, with YARP's `%.21g` (byte for byte what the previous
//! `careful synth` wrote: `DumpWriter::write_values` with the default float spelling).
//!
//! - old: the reader as it was: one line at a time through `dumper::parse_data` on that line,
//!   every payload through the generic `Bottle::parse_text`, on the `%.21g` file;
//! - new: `DataLogReader` (line parser called directly, flat numbers by
//!   `Bottle::parse_flat_numbers`) on the shortest-float file;
//! - and each reader on the other file, to show which change buys what; the reader as it was
//!   when issue 10 measured ≈ 250 ns per value (YARP's tokenizer transcribed literally); and the
//!   whole-file reader (`DumpFolder::read`, what `careful eval` uses), old and new.
//!
//! Both readers give the same Bottles on both files (checked before timing).
//!
//! `cargo bench --bench session_read`; `SESSION_READ_REPS` sets the repetitions (default 5,
//! the best and the median are printed); `SESSION_READ_ONLY=TEXT` times only the rows whose name
//! holds TEXT (for a profiler); `SESSION_READ_KEEP=DIR` keeps the two files in DIR.

use careful::session::dumper::{
    parse_data_with, BottleParse, DumpFolder, DumpOptions, DumpType, DumpWriter, Entry, Payload,
    StampMode,
};
use careful::session::replay::DataLogReader;
use careful::synth::{subject_dir, synthesize, SynthConfig};
use std::hint::black_box;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::time::Duration;
use yarp_proto::bottle::Bottle;
use yarp_proto::stamp::Stamp;
#[path = "../crates/yarp-proto/tests/it/oracle/mod.rs"]
mod oracle;

/// CPU time this thread has run, from `/proc/thread-self/schedstat` (ns on the CPU): on a
/// machine shared with other jobs it leaves out the time the thread waited for a core.
fn thread_cpu() -> Duration {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
    let ns = s.split_whitespace().next().and_then(|v| v.parse().ok());
    Duration::from_nanos(ns.unwrap_or(0))
}

/// The best and the median CPU time of `reps` runs of `f` (CPU time, not wall time: the
/// machine is shared; the best is closest to what the code costs).
fn timings(reps: usize, mut f: impl FnMut()) -> (Duration, Duration) {
    let mut v: Vec<Duration> = (0..reps)
        .map(|_| {
            let t = thread_cpu();
            f();
            thread_cpu() - t
        })
        .collect();
    v.sort();
    (v[0], v[reps / 2])
}

/// The old reader: what `DataLogReader` did before the fast path, one `parse_data` call per
/// line with the generic Bottle parser. Returns the payload values read.
fn read_old(path: &Path) -> usize {
    let mut r = std::io::BufReader::with_capacity(64 << 10, std::fs::File::open(path).unwrap());
    let mut buf = Vec::new();
    let mut values = 0;
    loop {
        buf.clear();
        if r.read_until(b'\n', &mut buf).unwrap() == 0 {
            return values;
        }
        let text = std::str::from_utf8(&buf).unwrap();
        if text.trim().is_empty() {
            continue;
        }
        for e in parse_data_with(
            text,
            DumpType::Bottle,
            StampMode::TxRx,
            path,
            BottleParse::Generic,
        )
        .unwrap()
        {
            values += payload_len(&e);
        }
    }
}

/// The reader as it was when issue 10 was filed: the same lines, each payload through YARP's
/// tokenizer transcribed literally (the test oracle `crates/yarp-proto/tests/it/oracle/`, what
/// `Bottle::parse_text` was then).
fn read_literal(path: &Path) -> usize {
    let f = std::io::BufReader::with_capacity(64 << 10, std::fs::File::open(path).unwrap());
    let mut values = 0;
    for line in f.lines() {
        let line = line.unwrap();
        let mut it = line.splitn(4, ' ');
        let seq: i32 = it.next().unwrap().parse().unwrap();
        let tx: f64 = it.next().unwrap().parse().unwrap();
        let rx: f64 = it.next().unwrap().parse().unwrap();
        black_box((seq, tx, rx));
        values += oracle::parse_text(it.next().unwrap_or("")).len();
    }
    values
}

/// The new reader: `DataLogReader` with its defaults.
fn read_new(path: &Path) -> usize {
    DataLogReader::open(path, DumpType::Bottle, StampMode::TxRx)
        .unwrap()
        .map(|e| payload_len(&e.unwrap()))
        .sum()
}

/// The whole-file reader, as `DumpFolder::read` was (generic parser) or is.
fn read_whole(path: &Path, parse: BottleParse) -> usize {
    let text = std::fs::read_to_string(path).unwrap();
    parse_data_with(&text, DumpType::Bottle, StampMode::TxRx, path, parse)
        .unwrap()
        .iter()
        .map(payload_len)
        .sum()
}

fn payload_len(e: &Entry) -> usize {
    match &e.payload {
        Payload::Bottle(b) => b.len(),
        Payload::Image { .. } => 0,
    }
}

/// Every entry's (seq, times, Bottle) through one reader, for the equality check.
fn all_entries(path: &Path, old: bool) -> Vec<(i32, f64, Option<f64>, Bottle)> {
    let entries: Vec<Entry> = if old {
        let text = std::fs::read_to_string(path).unwrap();
        parse_data_with(
            &text,
            DumpType::Bottle,
            StampMode::TxRx,
            path,
            BottleParse::Generic,
        )
        .unwrap()
    } else {
        DataLogReader::open(path, DumpType::Bottle, StampMode::TxRx)
            .unwrap()
            .map(Result::unwrap)
            .collect()
    };
    entries
        .into_iter()
        .map(|e| match e.payload {
            Payload::Bottle(b) => (e.seq, e.time, e.extra_time, b),
            Payload::Image { .. } => unreachable!("a MoCap stream"),
        })
        .collect()
}

/// Writes the frames of `shortest` again with YARP's `%.21g`, as the old `careful synth` did.
fn rewrite_as_yarp(shortest: &Path, dir: &Path) -> PathBuf {
    let folder = DumpFolder::read(shortest.parent().unwrap()).unwrap();
    let mut w = DumpWriter::create_at(dir, DumpOptions::bottles()).unwrap();
    let mut values = Vec::with_capacity(60);
    for e in &folder.entries {
        let Payload::Bottle(b) = &e.payload else {
            unreachable!("a MoCap stream")
        };
        values.clear();
        values.extend(b.iter().map(|v| v.as_f64().expect("a number")));
        w.write_values(
            Some(Stamp::new(e.seq, e.time)),
            e.extra_time.expect("tx+rx stamps"),
            &values,
        )
        .unwrap();
    }
    w.finish().unwrap().join("data.log")
}

fn main() {
    let reps: usize = std::env::var("SESSION_READ_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let tmp = tempfile::tempdir().unwrap();
    let keep = std::env::var_os("SESSION_READ_KEEP").map(PathBuf::from);
    let root = keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    let mut cfg = SynthConfig::standard(1);
    cfg.subjects = 1;
    synthesize(&cfg, &root.join("session")).unwrap();
    let new_file = subject_dir(&root.join("session"), 1).join("mocap/data.log");
    let old_file = rewrite_as_yarp(&new_file, &root.join("yarp-floats"));

    let size = |p: &Path| std::fs::metadata(p).unwrap().len() as f64;
    let (old_mb, new_mb) = (size(&old_file) / 1e6, size(&new_file) / 1e6);
    let values = read_new(&new_file);
    let lines = std::fs::read_to_string(&new_file).unwrap().lines().count();
    println!(
        "session_read: subject 1 of seed 1, {lines} MoCap lines, {values} values, {reps} runs"
    );
    println!(
        "mocap data.log: %.21g {old_mb:.1} MB, shortest {new_mb:.1} MB ({:.0} %); \
         15 subjects ≈ {:.0} MB → {:.0} MB",
        100.0 * new_mb / old_mb,
        15.0 * old_mb,
        15.0 * new_mb
    );

    // The same Bottles whichever reader, whichever file (the floats are the same doubles).
    let reference = all_entries(&old_file, true);
    for (file, old) in [(&old_file, false), (&new_file, true), (&new_file, false)] {
        assert!(all_entries(file, old) == reference, "{file:?} old={old}");
    }

    let rows = time_readers(&old_file, &new_file, reps, values);
    print_rows(&rows);
    if let Some(k) = keep {
        println!("files kept in {}", k.display());
    }
}

/// Each reader over each file (those `SESSION_READ_ONLY` names, the others NaN): the best and
/// the median of `reps` runs, ns per value of `values`.
fn time_readers(
    old_file: &Path,
    new_file: &Path,
    reps: usize,
    values: usize,
) -> Vec<(String, f64, f64)> {
    let ns = |d: Duration| d.as_nanos() as f64 / values as f64;
    let mut rows: Vec<(String, f64, f64)> = Vec::new();
    let only = std::env::var("SESSION_READ_ONLY").ok();
    for (name, f) in [
        (
            "old reader, %.21g file (before)",
            Box::new(|| read_old(old_file)) as Box<dyn Fn() -> usize>,
        ),
        ("old reader, shortest file", Box::new(|| read_old(new_file))),
        ("new reader, %.21g file", Box::new(|| read_new(old_file))),
        (
            "new reader, shortest file (after)",
            Box::new(|| read_new(new_file)),
        ),
        (
            "literal tokenizer, %.21g (issue 10)",
            Box::new(|| read_literal(old_file)),
        ),
        (
            "whole file, generic, %.21g (before)",
            Box::new(|| read_whole(old_file, BottleParse::Generic)),
        ),
        (
            "whole file, fast, shortest (after)",
            Box::new(|| read_whole(new_file, BottleParse::FastNumbers)),
        ),
    ] {
        if !only.as_deref().is_none_or(|o| name.contains(o)) {
            rows.push((name.to_string(), f64::NAN, f64::NAN));
            continue;
        }
        let (best, med) = timings(reps, || {
            black_box(f());
        });
        rows.push((name.to_string(), ns(best), ns(med)));
    }
    rows
}

/// The table of [`time_readers`]' rows, each against its "before".
fn print_rows(rows: &[(String, f64, f64)]) {
    println!(
        "{:<40} {:>10} {:>12} {:>12} {:>12}",
        "path (CPU time)", "best ns/val", "vs before", "median ns/val", "vs before"
    );
    for (i, (name, best, med)) in rows.iter().enumerate() {
        // Readers against the old reader, the whole-file reader against its old self.
        let before = if i < 5 { &rows[0] } else { &rows[5] };
        println!(
            "{name:<40} {best:>10.1} {:>11.2}x {med:>12.1} {:>11.2}x",
            before.1 / best,
            before.2 / med
        );
    }
}
