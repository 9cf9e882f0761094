//! Session folders: real `yarpdatadumper` output read back and re-written byte for byte, and
//! `session.toml` round trips and errors.

use careful::session::dumper::{DumpFolder, DumpOptions, DumpType, DumpWriter, Payload, StampMode};
use std::fs;
use std::path::{Path, PathBuf};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::stamp::Stamp;

fn capture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/datadumper")
        .join(name)
}

/// Re-writes a real folder from its decoded content and returns the new folder.
fn rewrite(folder: &DumpFolder, out: &Path) -> PathBuf {
    let (tx_time, rx_time) = match folder.info.stamp_mode {
        StampMode::TxRx => (true, true),
        StampMode::Tx => (true, false),
        // `rx;` is also what `--rxTime` alone writes; these captures are the default mode.
        StampMode::Rx => (false, false),
    };
    let opts = DumpOptions {
        kind: folder.info.kind,
        tx_time,
        rx_time,
        overwrite: false,
    };
    let mut w = DumpWriter::create(out, "dump", opts).unwrap();
    for e in &folder.info.events {
        w.connection(e.time, &e.port, e.connected).unwrap();
    }
    for entry in &folder.entries {
        let env = entry.envelope(folder.info.stamp_mode);
        let rx = entry.rx_time(folder.info.stamp_mode).unwrap_or(entry.time);
        match &entry.payload {
            Payload::Bottle(b) => w.write_bottle(env, rx, b).unwrap(),
            Payload::Image { code, .. } => {
                let img = folder.load_image_as_received(entry).unwrap();
                // The tag keeps the code the frame arrived with.
                assert_eq!(img.code, *code);
                w.write_image(env, rx, &img).unwrap()
            }
        }
    }
    w.finish().unwrap()
}

fn assert_same_files(real: &Path, ours: &Path) {
    let mut names: Vec<_> = fs::read_dir(real)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    let mut our_names: Vec<_> = fs::read_dir(ours)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    our_names.sort();
    assert_eq!(names, our_names, "same file set");
    for n in names {
        let a = fs::read(real.join(&n)).unwrap();
        let b = fs::read(ours.join(&n)).unwrap();
        assert_eq!(a, b, "{n:?} differs");
    }
}

#[test]
fn real_bottle_dump_is_decoded() {
    let f = DumpFolder::read(&capture("bottles")).unwrap();
    assert_eq!(f.info.kind, DumpType::Bottle);
    assert_eq!(f.info.stamp_mode, StampMode::TxRx);
    assert_eq!(f.info.source_port(), Some("/src/b"));
    assert_eq!(f.entries.len(), 3);
    for (k, e) in f.entries.iter().enumerate() {
        // The capture sent `k 0.25k "key"` with Stamp(100+k, 1600000000 + 0.01k).
        assert_eq!(e.seq, 100 + k as i32);
        assert!((e.time - (1600000000.0 + 0.01 * k as f64)).abs() < 1e-6);
        let Payload::Bottle(b) = &e.payload else {
            panic!()
        };
        assert_eq!(b.get(0), Some(&Value::Int32(k as i32)));
        assert_eq!(b.get(1).and_then(Value::as_f64), Some(0.25 * k as f64));
        assert_eq!(b.get(2).and_then(Value::as_str), Some("key"));
        assert!(e.extra_time.unwrap() > e.time);
    }
}

#[test]
fn real_image_dump_is_decoded() {
    let f = DumpFolder::read(&capture("images")).unwrap();
    assert_eq!(f.info.kind, DumpType::Image);
    for (k, e) in f.entries.iter().enumerate() {
        assert_eq!(
            e.envelope(f.info.stamp_mode),
            Some(Stamp::new(200 + k as i32, e.time))
        );
        let img = f.load_image(e).unwrap();
        assert_eq!((img.width, img.height), (4, 2));
        let rgb = img.to_rgb8().unwrap();
        // Pixel (x, y) = r x, g y, b k.
        for y in 0..2 {
            for x in 0..4 {
                let p = &rgb[(y * 4 + x) * 3..][..3];
                assert_eq!(p, &[x as u8, y as u8, k as u8]);
            }
        }
    }
}

#[test]
fn rewriting_real_dumps_reproduces_them_byte_for_byte() {
    let tmp = tempfile::tempdir().unwrap();
    for name in ["bottles", "images", "mono", "bgr", "noenv", "noenv_tx"] {
        let real = capture(name);
        let folder = DumpFolder::read(&real).unwrap();
        let out = tmp.path().join(name);
        let ours = rewrite(&folder, &out);
        assert_same_files(&real, &ours);
    }
}

#[test]
fn rewriting_into_an_existing_dir_adds_the_suffix() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = DumpFolder::read(&capture("bottles")).unwrap();
    let first = rewrite(&folder, tmp.path());
    let second = rewrite(&folder, tmp.path());
    assert_eq!(first, tmp.path().join("dump"));
    assert_eq!(second, tmp.path().join("dump_00001"));
    assert_same_files(&first, &second);
}

#[test]
fn data_log_errors_name_the_file_line_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("bad");
    fs::create_dir(&dir).unwrap();
    fs::copy(capture("bottles/info.log"), dir.join("info.log")).unwrap();
    fs::write(
        dir.join("data.log"),
        "100 1600000000.000000 1797168795.481794 0 0.0 key\n101 1600000000.010000 1797168795.582393 1 0.25 key\n102 abc 1797168795.682682 2 0.5 key\n",
    )
    .unwrap();
    let err = DumpFolder::read(&dir).unwrap_err().to_string();
    assert!(
        err.ends_with("data.log line 3: field 2 \"abc\" is not a time"),
        "{err}"
    );
    assert!(err.contains("bad"), "names the folder: {err}");
    fs::write(dir.join("data.log"), "100 1600000000.000000\n").unwrap();
    let err = DumpFolder::read(&dir).unwrap_err().to_string();
    assert!(err.contains("line 1: field 3: missing time"), "{err}");
    fs::remove_file(dir.join("info.log")).unwrap();
    let err = DumpFolder::read(&dir).unwrap_err().to_string();
    assert!(err.contains("info.log"), "{err}");
}

#[test]
fn nan_coordinates_survive_the_text_form() {
    let tmp = tempfile::tempdir().unwrap();
    let mut w = DumpWriter::create(tmp.path(), "m", DumpOptions::bottles()).unwrap();
    w.write_values(
        Some(Stamp::new(0, 1.0)),
        1.001,
        &[1.5, f64::NAN, -3.697314e28],
    )
    .unwrap();
    let f = DumpFolder::read(&w.finish().unwrap()).unwrap();
    let Payload::Bottle(b) = &f.entries[0].payload else {
        panic!()
    };
    let v: Vec<f64> = b.iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(v[0], 1.5);
    assert!(v[1].is_nan());
    assert_eq!(v[2], -3.697314e28);
    let _ = Bottle::new();
}

#[test]
fn value_rows_are_written_as_their_bottle_text() {
    let tmp = tempfile::tempdir().unwrap();
    let values = [
        160.36667324265568,
        0.0,
        1.0,
        -3.697314e28,
        0.000123,
        1797168795.481794,
    ];
    let mut w = DumpWriter::create(tmp.path(), "v", DumpOptions::bottles()).unwrap();
    w.write_values(Some(Stamp::new(3, 2.0)), 2.5, &values)
        .unwrap();
    let dir = w.finish().unwrap();
    let text = fs::read_to_string(dir.join("data.log")).unwrap();
    let b: Bottle = values.iter().map(|&v| Value::Float64(v)).collect();
    assert_eq!(text, format!("3 2.000000 2.500000 {}\n", b.to_text()));
}

mod session_toml {
    use careful::experiment::markers::MarkerLayout;
    use careful::experiment::protocol::Protocol;
    use careful::session::format::{SessionFile, Source, StreamEntry, StreamKind, FORMAT_VERSION};
    use careful::synth::params::SynthParams;
    use std::path::Path;

    fn sample() -> SessionFile {
        let table = Protocol::read(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/trial-sequence.csv"),
        )
        .unwrap();
        SessionFile {
            format: FORMAT_VERSION,
            subject: Some(4),
            labels_known: true,
            source: Source::Synth {
                seed: 9,
                subjects: 15,
                params: SynthParams::default().to_table(),
            },
            streams: vec![StreamEntry {
                port: "/optotrak/markers:o".into(),
                folder: "mocap".into(),
                kind: StreamKind::Mocap,
                layout: Some(MarkerLayout::XyzVisible),
                rate_hz: Some(100.0),
            }],
            trials: table.trials.clone(),
        }
    }

    #[test]
    fn the_trial_table_copy_is_the_embedded_protocol() {
        let table = Protocol::read(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/trial-sequence.csv"),
        )
        .unwrap();
        assert_eq!(table, Protocol::standard());
        // Row 15 of the real table: high, right, but slot T (6).
        let t15 = &table.trials[14];
        assert_eq!((t15.position_label.as_str(), t15.position_number), ("T", 6));
    }

    #[test]
    fn round_trip() {
        let s = sample();
        let text = s.to_toml();
        let back = SessionFile::parse(&text, Path::new("session.toml")).unwrap();
        assert_eq!(back, s);
        assert!(text.contains("kind = \"synth\""));
        assert!(text.contains("not_careful_median_s = 1.47"));
        assert_eq!(back.trials.len(), 80);
        assert_eq!(back.trials[79], Protocol::standard().trials[79]);
    }

    #[test]
    fn errors_name_the_place() {
        let s = sample().to_toml();
        let bad = s.replacen("weight = \"W1\"", "weight = \"W9\"", 1);
        let e = SessionFile::parse(&bad, Path::new("x/session.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("x/session.toml: "), "{e}");
        assert!(e.contains("line") && e.contains("W9"), "{e}");
        let bad = s.replacen("format = 1", "format = 7", 1);
        let e = SessionFile::parse(&bad, Path::new("session.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("format 7"), "{e}");
        let bad = s.replacen("folder = \"mocap\"", "folder = \"../etc\"", 1);
        let e = SessionFile::parse(&bad, Path::new("session.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("streams[0].folder"), "{e}");
        let bad = s.replacen("trial = 2\n", "trial = 1\n", 1);
        let e = SessionFile::parse(&bad, Path::new("session.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("trials[1].trial 1 does not follow 1"), "{e}");
        // The session layer keeps the synthetic parameters as a table; the synthesiser checks
        // them when it reads them back.
        let bad = s.replacen("\ncareful_peak_at = 0.4\n", "\ncareful_peak_at = 0.99\n", 1);
        let file = SessionFile::parse(&bad, Path::new("session.toml")).unwrap();
        let Source::Synth { params, .. } = &file.source else {
            panic!("{:?}", file.source)
        };
        let e = SynthParams::from_table(params).unwrap_err();
        assert!(e.contains("source.params: careful_peak_at"), "{e}");
        let bad = s.replacen(
            "\ncareful_peak_at = 0.4\n",
            "\ncareful_peak_at = \"x\"\n",
            1,
        );
        let file = SessionFile::parse(&bad, Path::new("session.toml")).unwrap();
        let Source::Synth { params, .. } = &file.source else {
            panic!()
        };
        let e = SynthParams::from_table(params).unwrap_err();
        assert!(e.contains("careful_peak_at"), "{e}");
        let bad = format!("{s}\nsurprise = 1\n");
        let e = SessionFile::parse(&bad, Path::new("session.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("surprise"), "{e}");
    }

    #[test]
    fn missing_stream_folders_are_reported() {
        let tmp = tempfile::tempdir().unwrap();
        let s = sample();
        s.write(tmp.path()).unwrap();
        let back = SessionFile::read(tmp.path()).unwrap();
        let e = back.check_folders(tmp.path()).unwrap_err().to_string();
        assert!(
            e.contains("/optotrak/markers:o") && e.contains("info.log"),
            "{e}"
        );
    }
}

#[test]
fn real_dumps_in_other_modes_are_decoded() {
    let mono = DumpFolder::read(&capture("mono")).unwrap();
    assert_eq!(mono.info.stamp_mode, StampMode::Rx);
    let img = mono.load_image(&mono.entries[1]).unwrap();
    assert_eq!(
        (img.code, img.width, img.height),
        (yarp_proto::image::PixelCode::MONO, 8, 2)
    );
    assert_eq!(
        mono.entries[1].envelope(StampMode::Rx),
        Some(Stamp::new(301, 1600000000.5))
    );
    let bgr = DumpFolder::read(&capture("bgr")).unwrap();
    let Payload::Image { code, .. } = &bgr.entries[0].payload else {
        panic!()
    };
    assert_eq!(*code, yarp_proto::image::PixelCode::BGR);
    // Stored as RGB: the first pixel's bytes in memory (frame 0) were b=0 g=7 r=200.
    let rgb = bgr.load_image(&bgr.entries[0]).unwrap().to_rgb8().unwrap();
    assert_eq!(&rgb[..3], &[200, 7, 0]);
    let tx = DumpFolder::read(&capture("noenv_tx")).unwrap();
    assert_eq!(tx.entries[0].seq, -1);
    assert_eq!(tx.entries[0].time, 0.0);
    assert!(tx.entries[0].rx_time(StampMode::Tx).unwrap() > 1.7e9);
    assert_eq!(tx.entries[0].envelope(StampMode::Tx), None);
    let rx = DumpFolder::read(&capture("noenv")).unwrap();
    assert_eq!(rx.entries[2].extra_time, None);
    let Payload::Bottle(b) = &rx.entries[2].payload else {
        panic!()
    };
    assert_eq!(
        b.to_text(),
        "2 0.200000000000000011102 \"no envelope\" [ok]"
    );
}

/// Every payload line of the real `yarpdatadumper` captures and of the recorded text-carrier
/// vectors (`proto/vectors/*.txt`), read with the fast path and with the generic parser: the
/// same Bottles, bit for bit, and the same entries whichever reader.
#[test]
fn the_fast_path_reads_real_lines_as_the_generic_parser_does() {
    use careful::session::dumper::{parse_data_with, BottleParse};
    use careful::session::replay::DataLogReader;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut checked = 0;
    for name in ["bottles", "noenv", "noenv_tx", "images", "bgr", "mono"] {
        let dir = capture(name);
        let folder = DumpFolder::read(&dir).unwrap();
        let path = dir.join("data.log");
        let text = fs::read_to_string(&path).unwrap();
        let (kind, mode) = (folder.info.kind, folder.info.stamp_mode);
        let generic = parse_data_with(&text, kind, mode, &path, BottleParse::Generic).unwrap();
        let fast = parse_data_with(&text, kind, mode, &path, BottleParse::FastNumbers).unwrap();
        assert_eq!(fast, generic, "{name}");
        assert_eq!(folder.entries, generic, "{name}: DumpFolder::read");
        let streamed: Vec<_> = DataLogReader::open(&path, kind, mode)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(streamed, generic, "{name}: DataLogReader");
        checked += generic.len();
    }
    // Payload text as YARP's own text carrier printed it, one Bottle per line.
    for f in fs::read_dir(root.join("proto/vectors")).unwrap() {
        let p = f.unwrap().path();
        if p.extension().is_none_or(|e| e != "txt") {
            continue;
        }
        for line in fs::read_to_string(&p).unwrap().lines() {
            if let Some(fast) = Bottle::parse_flat_numbers(line) {
                assert_eq!(
                    fast.to_bytes(),
                    Bottle::parse_text(line).to_bytes(),
                    "{}: {line:?}",
                    p.display()
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 20, "{checked} lines");
}

/// A synthetic session (shortest floats) read back: the values are the doubles the generator
/// made, bit for bit (the `%.21g` file of the same frames gives the same Bottles), and the
/// shortest file is smaller.
#[test]
fn synthetic_mocap_reads_back_bit_exactly_in_both_spellings() {
    use careful::session::dumper::{parse_data_with, BottleParse};
    use careful::synth::{subject_dir, synthesize, SynthConfig};
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = SynthConfig::standard(3);
    cfg.subjects = 1;
    cfg.protocol = careful::experiment::protocol::Protocol::standard().select(&[17, 18]);
    synthesize(&cfg, tmp.path()).unwrap();
    let dir = subject_dir(tmp.path(), 1).join("mocap");
    let short = DumpFolder::read(&dir).unwrap();
    assert!(short.entries.len() > 100);
    // The same frames with YARP's spelling.
    let mut w = DumpWriter::create(tmp.path(), "yarp", DumpOptions::bottles()).unwrap();
    for e in &short.entries {
        let Payload::Bottle(b) = &e.payload else {
            panic!("a MoCap stream")
        };
        let v: Vec<f64> = b.iter().map(|v| v.as_f64().unwrap()).collect();
        w.write_values(Some(Stamp::new(e.seq, e.time)), e.extra_time.unwrap(), &v)
            .unwrap();
    }
    let yarp_dir = w.finish().unwrap();
    let long = DumpFolder::read(&yarp_dir).unwrap();
    let bits = |f: &DumpFolder| -> Vec<Vec<u8>> {
        f.entries
            .iter()
            .map(|e| match &e.payload {
                Payload::Bottle(b) => b.to_bytes(),
                Payload::Image { .. } => panic!("a MoCap stream"),
            })
            .collect()
    };
    assert_eq!(bits(&short), bits(&long));
    let path = dir.join("data.log");
    let text = fs::read_to_string(&path).unwrap();
    let generic = parse_data_with(
        &text,
        DumpType::Bottle,
        short.info.stamp_mode,
        &path,
        BottleParse::Generic,
    )
    .unwrap();
    assert_eq!(generic, short.entries);
    let size = |p: &Path| fs::metadata(p.join("data.log")).unwrap().len();
    assert!(
        size(&dir) * 10 < size(&yarp_dir) * 9,
        "shortest {} vs %.21g {}",
        size(&dir),
        size(&yarp_dir)
    );
    // A float of every line reads as a float, not as an integer or a word.
    assert!(text
        .lines()
        .all(|l| !l.contains(" 0 ") && !l.contains("NaN")));
}
