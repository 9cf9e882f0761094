//! Session folders: real `yarpdatadumper` output read back and re-written byte for byte, and
//! `session.toml` round trips and errors.

use careful::session::dumper::{DumpFolder, DumpOptions, DumpType, DumpWriter, Payload, StampMode};
use careful::yarp::bottle::{Bottle, Value};
use careful::yarp::stamp::Stamp;
use std::fs;
use std::path::{Path, PathBuf};

fn capture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/datadumper")
        .join(name)
}

/// Re-writes a real folder from its decoded content and returns the new folder.
fn rewrite(folder: &DumpFolder, out: &Path) -> PathBuf {
    let opts = DumpOptions {
        kind: folder.info.kind,
        tx_time: true,
        rx_time: true,
        overwrite: false,
    };
    let mut w = DumpWriter::create(out, "dump", opts).unwrap();
    for e in &folder.info.events {
        w.connection(e.time, &e.port, e.connected).unwrap();
    }
    for entry in &folder.entries {
        let env = entry.envelope(folder.info.stamp_mode);
        let rx = entry.rx_time(folder.info.stamp_mode).unwrap();
        match &entry.payload {
            Payload::Bottle(b) => w.write_bottle(env, rx, b).unwrap(),
            Payload::Image { code, .. } => {
                let img = folder.load_image(entry).unwrap();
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
    for name in ["bottles", "images"] {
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
