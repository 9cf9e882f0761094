//! Reading a recorded session: the text Bottle parser per value, and a whole MoCap `data.log`
//! read through the dumper's reader, against the old path (YARP's tokenizer transcribed
//! literally, as `Bottle::parse_text` was: now the test oracle `crates/yarp-proto/tests/it/oracle/`,
//! whose per-token rule is a specification rather than YARP's loop) and against bare `f64` parsing of
//! the same numbers, in the same run.
//!
//! The stream is what `careful synth` writes for the Optotrak: 100 Hz, 15 markers × (x y z
//! visible) = 60 values per line, each float in YARP's `%.21g` (and, for comparison, in the
//! shortest form that reads back exactly).
//!
//! `cargo bench --bench text_parse`; `TEXT_PARSE_LINES` sets the lines (default 30000: five
//! minutes of MoCap, 1.8 M values).

use careful::session::dumper::{DumpOptions, DumpType, DumpWriter, StampMode};
use careful::session::replay::DataLogReader;
use std::hint::black_box;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use yarp_proto::bottle::Bottle;
use yarp_proto::stamp::Stamp;

#[path = "../crates/yarp-proto/tests/it/oracle/mod.rs"]
mod oracle;

const VALUES: usize = 60;

/// One MoCap frame: marker coordinates in millimetres and the visibility flags.
fn frame(i: usize) -> Vec<f64> {
    let t = i as f64 * 0.01;
    (0..VALUES)
        .map(|k| {
            if k % 4 == 3 {
                ((i / 97 + k) % 2) as f64
            } else {
                300.0 * (t * 0.7 + k as f64).sin() + 0.001 * k as f64
            }
        })
        .collect()
}

/// Median of `reps` timings of `f`.
fn median(reps: usize, mut f: impl FnMut()) -> Duration {
    let mut v: Vec<Duration> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect();
    v.sort();
    v[reps / 2]
}

/// The old way of reading a `data.log`: line by line, the sequence and time fields split off,
/// the payload through YARP's tokenizer transcribed (the test oracle; what `Bottle::parse_text`
/// was).
fn read_old_path(path: &Path) -> usize {
    let f = std::io::BufReader::with_capacity(64 << 10, std::fs::File::open(path).unwrap());
    let mut values = 0;
    for line in f.lines() {
        let line = line.unwrap();
        let mut it = line.splitn(3, ' ');
        let seq: i32 = it.next().unwrap().parse().unwrap();
        let time: f64 = it.next().unwrap().parse().unwrap();
        let b = oracle::parse_text(it.next().unwrap_or(""));
        black_box((seq, time));
        values += b.len();
    }
    values
}

/// Reading through the dumper's reader (`DataLogReader`, which parses with `Bottle::parse_text`).
fn read_new_path(path: &Path) -> usize {
    DataLogReader::open(path, DumpType::Bottle, StampMode::Rx)
        .unwrap()
        .map(|e| match e.unwrap().payload {
            careful::session::dumper::Payload::Bottle(b) => b.len(),
            _ => 0,
        })
        .sum()
}

/// The payloads of `lines` MoCap frames, each float in YARP's `%.21g` or, when `shortest`, in
/// the shortest form that reads back exactly.
fn payloads(lines: usize, shortest: bool) -> Vec<String> {
    (0..lines)
        .map(|i| {
            let f = frame(i);
            if shortest {
                f.iter()
                    .map(|v| format!("{v:?}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            } else {
                Bottle(f.into_iter().map(Into::into).collect()).to_text()
            }
        })
        .collect()
}

/// The per-value rows: the old parser, `parse_text` and `parse_flat_numbers`, and bare `f64`
/// parsing, over `payloads` (`n` values in all), ns per value.
fn print_parse_rows(digits: &str, payloads: &[String], reps: usize, n: f64) {
    // The same parse results, old and new.
    assert_eq!(
        Bottle::parse_text(&payloads[7]).to_bytes(),
        oracle::parse_text(&payloads[7]).to_bytes()
    );
    let old = median(reps, || {
        for p in payloads {
            black_box(oracle::parse_text(p));
        }
    });
    let new = median(reps, || {
        for p in payloads {
            black_box(Bottle::parse_text(p));
        }
    });
    let flat = median(reps, || {
        for p in payloads {
            black_box(Bottle::parse_flat_numbers(p));
        }
    });
    let bare = median(reps, || {
        for p in payloads {
            for tok in p.split(' ') {
                black_box(tok.parse::<f64>().unwrap());
            }
        }
    });
    let ns = |d: Duration| d.as_nanos() as f64 / n;
    println!(
        "{:<34} {:>12.1} {:>12.1} {:>12.1} {:>9.2}x {:>9.2}x",
        format!("{digits}: parse_text"),
        ns(old),
        ns(new),
        ns(bare),
        ns(old) / ns(new),
        ns(new) / ns(bare)
    );
    println!(
        "{:<34} {:>12.1} {:>12.1} {:>12.1} {:>9.2}x {:>9.2}x",
        format!("{digits}: parse_flat_numbers"),
        ns(old),
        ns(flat),
        ns(bare),
        ns(old) / ns(flat),
        ns(flat) / ns(bare)
    );
}

/// A whole `data.log` in `folder`: the shortest-form payloads written as lines by hand, or (the
/// `%.21g` ones) the frames through the dumper, as a recording has them.
fn write_data_log(folder: &Path, payloads: &[String], shortest: bool) -> PathBuf {
    if shortest {
        std::fs::create_dir_all(folder).unwrap();
        let mut text = String::new();
        for (i, p) in payloads.iter().enumerate() {
            text.push_str(&format!("{i} {:.6} {p}\n", 1.6e9 + i as f64 * 0.01));
        }
        let path = folder.join("data.log");
        std::fs::write(&path, text).unwrap();
        path
    } else {
        let mut w = DumpWriter::create_at(folder, DumpOptions::bottles()).unwrap();
        for i in 0..payloads.len() {
            let t = 1.6e9 + i as f64 * 0.01;
            w.write_values(Some(Stamp::new(i as i32, t)), t, &frame(i))
                .unwrap();
        }
        w.finish().unwrap();
        folder.join("data.log")
    }
}

/// The whole-file rows: `path` read the old way and through the dumper's reader, ns per value
/// (`n` values) and MB/s.
fn print_read_rows(digits: &str, path: &Path, reps: usize, n: f64) {
    let ns = |d: Duration| d.as_nanos() as f64 / n;
    let bytes = std::fs::metadata(path).unwrap().len() as f64;
    assert_eq!(read_old_path(path), read_new_path(path));
    let old = median(reps, || {
        black_box(read_old_path(path));
    });
    let new = median(reps, || {
        black_box(read_new_path(path));
    });
    println!(
        "{:<34} {:>12.1} {:>12.1} {:>12} {:>9.2}x {:>10}",
        format!("{digits}: read data.log"),
        ns(old),
        ns(new),
        "",
        ns(old) / ns(new),
        ""
    );
    println!(
        "{:<34} {:>11.1}M {:>11.1}M  ({:.1} MB file; MB/s)",
        "",
        bytes / old.as_secs_f64() / 1e6,
        bytes / new.as_secs_f64() / 1e6,
        bytes / 1e6
    );
}

fn main() {
    let lines: usize = std::env::var("TEXT_PARSE_LINES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(30_000);
    let reps = 5;
    let dir = tempfile::tempdir().unwrap();
    println!(
        "text_parse: {lines} lines of {VALUES} values ({} values), median of {reps}",
        lines * VALUES
    );
    println!(
        "{:<34} {:>12} {:>12} {:>12} {:>10} {:>10}",
        "digits / what", "old ns/val", "new ns/val", "f64 ns/val", "old/new", "new/f64"
    );
    let n = (lines * VALUES) as f64;
    for (digits, shortest) in [("%.21g (YARP)", false), ("shortest", true)] {
        let payloads = payloads(lines, shortest);
        print_parse_rows(digits, &payloads, reps, n);
        // A whole data.log, as a session reader reads it.
        let folder = dir.path().join(if shortest { "short" } else { "yarp" });
        let path = write_data_log(&folder, &payloads, shortest);
        print_read_rows(digits, &path, reps, n);
    }
}
