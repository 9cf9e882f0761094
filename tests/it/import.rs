//! `careful import` on small folders written in each layout the published dataset comes in:
//! the dataset's own (`mocap/<participant>/*.csv`, `data/cam_<K>/<participant>/<trial>/` with
//! JPEG frames written by OpenCV and a `data.txt`, a participant's `data.log`) and the
//! subject-first dumper folders (a real `yarpdatadumper` capture). The sessions that come out are
//! checked stream by stream, read by the evaluation and by `careful segment-report`, and every
//! documented error and warning is provoked.

use careful::eval::{run_session, EvalParams};
use careful::experiment::protocol::Protocol;
use careful::pipeline::offline::Refusal;
use careful::session::dumper::{DumpFolder, DumpType, Payload, StampMode};
use careful::session::format::{CameraLayout, SessionFile, Source, StreamKind};
use careful::session::import::{
    expected_header, import, parse_data_txt, parse_mocap_csv, ImportPlan, ImportSummary,
    WarningKind,
};
use opencv::core::{Mat, Rect, Scalar, Vector, CV_8UC3};
use opencv::{imgcodecs, imgproc};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Start of subject 1's recording (YARP time, s).
const T0: f64 = 1_620_000_000.0;
/// Optotrak's value for a coordinate it could not measure.
const MISSING: f64 = -3.697314e28;

fn header() -> String {
    expected_header().join(", ")
}

/// A dataset row: marker k at (100k + i, 200 + i/2, 300.25); marker 4 occluded on odd rows
/// (coordinates Optotrak's missing value), marker 5's x empty on row 2.
fn row(id: i64, t: f64, i: usize) -> String {
    let mut cells = vec![id.to_string(), format!("{t:.6}")];
    for k in 1..=15 {
        let occluded = k == 4 && i % 2 == 1;
        if occluded {
            cells.extend([
                MISSING.to_string(),
                MISSING.to_string(),
                MISSING.to_string(),
            ]);
        } else if k == 5 && i == 2 {
            cells.extend(["".into(), "1".into(), "2".into()]);
        } else {
            cells.push(format!("{}", 100.0 * k as f64 + i as f64));
            cells.push(format!("{}", 200.0 + i as f64 / 2.0));
            cells.push("300.25".into());
        }
        cells.push(if occluded { "1" } else { "0" }.into());
    }
    cells.join(", ")
}

/// One trial's CSV: `n` rows at 100 Hz from `t0`.
fn write_trial(dir: &Path, name: &str, first_id: i64, t0: f64, n: usize) {
    fs::create_dir_all(dir).unwrap();
    let mut text = header() + "\n";
    for i in 0..n {
        text += &row(first_id + i as i64, t0 + 0.01 * i as f64, i);
        text += "\n";
    }
    fs::write(dir.join(name), text).unwrap();
}

/// A `w`×`h` JPEG through OpenCV: a bright square on a dark table, moved by `step`.
fn write_jpeg(path: &Path, w: i32, h: i32, step: i32) {
    let mut m = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(30.0)).unwrap();
    let side = h / 3;
    let x = (4 + 3 * step).min(w - side);
    imgproc::rectangle(
        &mut m,
        Rect::new(x, h / 3, side, side),
        Scalar::new(220.0, 200.0, 180.0, 0.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .unwrap();
    assert!(imgcodecs::imwrite(path.to_str().unwrap(), &m, &Vector::new()).unwrap());
}

/// A trial folder: frames `first..first+n` (`%08d.jpg`) at 22 Hz from `t0`, and a `data.txt`
/// (time, frame number) unless `data_txt` is false. Returns the frame times.
fn write_camera_trial(
    dir: &Path,
    first: usize,
    n: usize,
    t0: f64,
    size: (i32, i32),
    data_txt: bool,
) -> Vec<f64> {
    fs::create_dir_all(dir).unwrap();
    let times: Vec<f64> = (0..n).map(|j| t0 + j as f64 / 22.0).collect();
    let mut txt = String::new();
    for (j, t) in times.iter().enumerate() {
        write_jpeg(
            &dir.join(format!("{:08}.jpg", first + j)),
            size.0,
            size.1,
            j as i32,
        );
        txt += &format!("{t:.6} {:08}\n", first + j);
    }
    if data_txt {
        fs::write(dir.join("data.txt"), txt).unwrap();
    }
    times
}

/// Start of trial `k` (0-based) of a subject whose recording starts at `base`: the trial files
/// follow each other (60 rows, 0.6 s), as cut from one recording.
fn trial_start(base: f64, k: usize) -> f64 {
    base + 0.6 * k as f64
}

/// Camera frames per trial: 13 at 22 Hz cover the 0.6 s trial.
const FRAMES: usize = 13;

/// What the camera-first fixture holds, for the checks.
struct CameraFirst {
    plan: ImportPlan,
    /// Subject 1's cam_0 frame times, trials 17, 18 (data.txt) and 19 (participant data.log).
    cam0_times: Vec<f64>,
}

/// The dataset's layout, small:
/// - MoCap: P001 trials 17–19 (60 rows each), P002 trials 17–18, a folder `notes` (no number);
/// - cam_0: P001 trials 17 and 18 (13 frames each, plus a stray `Thumbs.db` in 18) with
///   `data.txt`, 19 (13 frames) without, timed by `P001/data.log` (`TIME FRAME`); P002 trial 17
///   (3 frames, stamps an hour off its MoCap) and 18 (empty); P003 (no MoCap);
/// - cam_1: P001 trial 17 (3 frames, 96×72) and 20 (no MoCap); no P002;
/// - `calibration/` beside the cameras.
fn camera_first(root: &Path) -> CameraFirst {
    let mocap = root.join("mocap");
    let data = root.join("data");
    let t1 = T0;
    let t2 = T0 + 3600.0;
    for (k, trial) in [17, 18, 19].into_iter().enumerate() {
        write_trial(
            &mocap.join("P001"),
            &format!("P001_Trial_{trial:03}.csv"),
            60 * k as i64,
            trial_start(t1, k),
            60,
        );
    }
    for (k, trial) in [17, 18].into_iter().enumerate() {
        write_trial(
            &mocap.join("P002"),
            &format!("P002_Trial_{trial:03}.csv"),
            60 * k as i64,
            trial_start(t2, k),
            60,
        );
    }
    fs::create_dir_all(mocap.join("notes")).unwrap();
    let p1 = data.join("cam_0/P001");
    let mut cam0_times =
        write_camera_trial(&p1.join("P001_Trial_017"), 0, FRAMES, t1, (64, 48), true);
    cam0_times.extend(write_camera_trial(
        &p1.join("P001_Trial_018"),
        FRAMES,
        FRAMES,
        trial_start(t1, 1),
        (64, 48),
        true,
    ));
    fs::write(p1.join("P001_Trial_018/Thumbs.db"), b"x").unwrap();
    // Trial 19 has no data.txt: its stamps come from the participant's data.log, which holds
    // every frame of the participant, slightly different from data.txt's so the test can tell
    // which file timed a frame.
    let t19 = write_camera_trial(
        &p1.join("P001_Trial_019"),
        2 * FRAMES,
        FRAMES,
        trial_start(t1, 2),
        (64, 48),
        false,
    );
    let mut log = String::new();
    for (n, t) in cam0_times.iter().chain(&t19).enumerate() {
        let t = if n >= 2 * FRAMES { t + 0.001 } else { t + 0.5 };
        log += &format!("{t:.6} {n:08}\n");
    }
    fs::write(p1.join("data.log"), log).unwrap();
    cam0_times.extend(t19.iter().map(|t| t + 0.001));
    let p2 = data.join("cam_0/P002");
    write_camera_trial(
        &p2.join("P002_Trial_017"),
        0,
        3,
        t2 + 3600.0,
        (64, 48),
        true,
    );
    fs::create_dir_all(p2.join("P002_Trial_018")).unwrap();
    write_camera_trial(
        &data.join("cam_0/P003/P003_Trial_017"),
        0,
        2,
        T0 + 7200.0,
        (64, 48),
        true,
    );
    let c1 = data.join("cam_1/P001");
    write_camera_trial(&c1.join("P001_Trial_017"), 0, 3, t1 + 0.1, (96, 72), true);
    write_camera_trial(
        &c1.join("P001_Trial_020"),
        3,
        2,
        trial_start(t1, 3),
        (96, 72),
        true,
    );
    fs::create_dir_all(data.join("calibration")).unwrap();
    CameraFirst {
        plan: ImportPlan {
            mocap,
            cameras: Some(data),
            only_cameras: None,
            trials: None,
            out: root.join("out"),
        },
        cam0_times,
    }
}

fn kinds(s: &ImportSummary) -> Vec<WarningKind> {
    s.warnings.iter().map(|w| w.kind.clone()).collect()
}

#[test]
fn the_datasets_own_layout_becomes_sessions() {
    let tmp = tempfile::tempdir().unwrap();
    let fx = camera_first(tmp.path());
    let plan = &fx.plan;
    let summary = import(plan).unwrap();
    assert_eq!(summary.camera_layout, Some(CameraLayout::CameraFirst));
    type Counts = (u32, usize, Vec<(u32, usize)>);
    let got: Vec<Counts> = summary
        .subjects
        .iter()
        .map(|r| {
            let cams = r.camera_frames.iter().map(|(k, n)| (*k, *n)).collect();
            (r.subject, r.trials, cams)
        })
        .collect();
    assert_eq!(
        got,
        vec![(1, 3, vec![(0, 39), (1, 3)]), (2, 2, vec![(0, 3)])]
    );
    assert_eq!(summary.subjects[0].mocap_frames, 180);

    // Everything left out is named, and nothing else.
    let mut want = vec![
        WarningKind::UnnumberedFolder,
        WarningKind::NotACameraFolder,
        WarningKind::NoMocapSubject {
            camera: Some(0),
            subject: 3,
        },
        WarningKind::UnexpectedFile,
        WarningKind::NoMocapTrial {
            camera: 1,
            subject: 1,
            trial: 20,
        },
        WarningKind::NoCameraTrial {
            camera: 1,
            subject: 1,
            trial: 18,
        },
        WarningKind::NoCameraTrial {
            camera: 1,
            subject: 1,
            trial: 19,
        },
        WarningKind::NoFrames {
            camera: 0,
            subject: 2,
            trial: 18,
        },
        WarningKind::NoOverlap {
            camera: 0,
            subject: 2,
            trial: 17,
            frames: (T0 + 7200.0, T0 + 7200.0 + 2.0 / 22.0),
            mocap: (T0 + 3600.0, T0 + 3600.59),
        },
        WarningKind::NoCameraSubject {
            camera: Some(1),
            subject: 2,
        },
    ];
    let mut got = kinds(&summary);
    let key = |k: &WarningKind| format!("{k:?}");
    want.sort_by_key(key);
    got.sort_by_key(key);
    assert_eq!(got.len(), want.len(), "{:#?}", summary.warnings);
    for (g, w) in got.iter().zip(&want) {
        match (g, w) {
            (
                WarningKind::NoOverlap {
                    frames: f,
                    mocap: m,
                    ..
                },
                WarningKind::NoOverlap {
                    frames: wf,
                    mocap: wm,
                    ..
                },
            ) => {
                for (a, b) in [(f.0, wf.0), (f.1, wf.1), (m.0, wm.0), (m.1, wm.1)] {
                    assert!((a - b).abs() < 1e-5, "{g:?} vs {w:?}");
                }
            }
            _ => assert_eq!(g, w),
        }
    }
    let stray = summary
        .warnings
        .iter()
        .find(|w| w.kind == WarningKind::UnexpectedFile)
        .unwrap();
    assert!(stray.path.ends_with("P001_Trial_018/Thumbs.db"));
    assert!(
        stray.to_string().contains("not a .jpg frame or data.txt"),
        "{stray}"
    );

    // session.toml: streams, source, the trial table with its labels.
    let dir = plan.out.join("subject_01");
    let s = SessionFile::read(&dir).unwrap();
    s.check_folders(&dir).unwrap();
    assert_eq!(s.subject, Some(1));
    assert!(s.labels_known);
    let Source::Import {
        camera_layout,
        trials,
        ..
    } = &s.source
    else {
        panic!("{:?}", s.source)
    };
    assert_eq!(*camera_layout, Some(CameraLayout::CameraFirst));
    assert!(trials.contains("embedded"), "{trials}");
    let streams: Vec<(&str, &str, StreamKind)> = s
        .streams
        .iter()
        .map(|e| (e.port.as_str(), e.folder.as_str(), e.kind))
        .collect();
    assert_eq!(
        streams,
        vec![
            ("/optotrak/markers:o", "mocap", StreamKind::Mocap),
            ("/keyboard/keys:o", "keys", StreamKind::Keys),
            ("/icub/cam/left", "camera", StreamKind::Camera),
            ("/cam_1", "cam_1", StreamKind::Other),
        ]
    );
    let table = Protocol::standard();
    assert_eq!(s.trials.clone(), table.select(&[17, 18, 19]).trials);

    // The iCub camera: one image_jpg stream, stamps from data.txt (trials 17, 18) and data.log
    // (trial 19), frames copied byte for byte and decodable.
    let cam = DumpFolder::read(&dir.join("camera")).unwrap();
    assert_eq!(cam.info.kind, DumpType::ImageJpg);
    assert_eq!(cam.info.stamp_mode, StampMode::Tx);
    assert_eq!(cam.info.source_port(), Some("/icub/cam/left"));
    assert_eq!(cam.entries.len(), 3 * FRAMES);
    for (i, (e, want)) in cam.entries.iter().zip(&fx.cam0_times).enumerate() {
        assert_eq!(e.seq, i as i32);
        assert!(
            (e.time - want).abs() < 1e-6,
            "frame {i}: {} vs {want}",
            e.time
        );
        let Payload::Image { file, code } = &e.payload else {
            panic!()
        };
        assert_eq!(file, &format!("{i:08}.jpg"));
        assert_eq!(code.name(), "rgb");
    }
    let src = plan.cameras.as_ref().unwrap().join("cam_0/P001");
    assert_eq!(
        fs::read(dir.join("camera/00000015.jpg")).unwrap(),
        fs::read(src.join("P001_Trial_018/00000015.jpg")).unwrap()
    );
    assert_eq!(
        fs::read(dir.join("camera/00000030.jpg")).unwrap(),
        fs::read(src.join("P001_Trial_019/00000030.jpg")).unwrap()
    );
    let img = cam.load_image(&cam.entries[3]).unwrap();
    assert_eq!((img.width, img.height), (64, 48));
    let side = DumpFolder::read(&dir.join("cam_1")).unwrap();
    assert_eq!(side.entries.len(), 3);
    let img = side.load_image(&side.entries[0]).unwrap();
    assert_eq!((img.width, img.height), (96, 72));

    // MoCap: every row, values as in the file (occluded marker 4 keeps Optotrak's value).
    let mocap = DumpFolder::read(&dir.join("mocap")).unwrap();
    assert_eq!(mocap.entries.len(), 180);
    let e = &mocap.entries[61]; // trial 18, row 1
    assert_eq!(e.seq, 61);
    assert!((e.time - (trial_start(T0, 1) + 0.01)).abs() < 1e-6);
    let Payload::Bottle(b) = &e.payload else {
        panic!()
    };
    let v: Vec<f64> = b.iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(v.len(), 60);
    assert_eq!(&v[0..4], &[101.0, 200.5, 300.25, 0.0]);
    assert_eq!(&v[12..16], &[MISSING, MISSING, MISSING, 1.0]);
    let Payload::Bottle(b) = &mocap.entries[62].payload else {
        panic!()
    };
    assert!(b.get(16).unwrap().as_f64().unwrap().is_nan(), "empty cell");

    // Keys: one press at each trial's first sample, one after the last.
    let keys = DumpFolder::read(&dir.join("keys")).unwrap();
    let times: Vec<f64> = keys.entries.iter().map(|e| e.time).collect();
    let want = [T0, T0 + 0.6, T0 + 1.2, T0 + 1.79];
    assert_eq!(times.len(), want.len());
    for (t, w) in times.iter().zip(want) {
        assert!((t - w).abs() < 1e-6, "{times:?}");
    }

    // Subject 3 has camera frames but no MoCap: no session.
    assert!(!plan.out.join("subject_03").exists());

    // The evaluation reads every stream of both sessions, every frame and image decoded.
    let results = run_session(&plan.out, &EvalParams::default()).unwrap();
    let trials: Vec<(u32, u32)> = results.iter().map(|t| (t.subject, t.trial)).collect();
    assert_eq!(trials, vec![(1, 17), (1, 18), (1, 19), (2, 17), (2, 18)]);
    for t in &results {
        let id = (t.subject, t.trial);
        assert_eq!(t.mocap.skipped_samples, 0, "{id:?}");
        let flow = t.flow.as_ref().expect("a camera stream");
        assert_eq!(flow.skipped_samples, 0, "{id:?}");
        // Subject 1's streams cover each trial between its key presses: the stamps landed
        // where the trial files put them (the rule may still find no movement in them).
        if t.subject == 1 {
            for r in [&t.mocap.offline, &flow.offline] {
                assert!(
                    !matches!(r, Err(Refusal::Cut { .. } | Refusal::NoSamples(_))),
                    "{id:?}: {r:?}"
                );
            }
        }
    }

    // And so does `careful segment-report`.
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["segment-report", "--json"])
        .arg(&plan.out)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["trials"], 5);
    assert!(!v["flow"].is_null(), "{v}");

    // Importing again into the same place is refused, before anything is written.
    let e = import(plan).unwrap_err().to_string();
    assert!(e.contains("subject_01: already holds a session"), "{e}");
}

#[test]
fn the_command_imports_one_camera_and_lists_what_it_left_out() {
    let tmp = tempfile::tempdir().unwrap();
    let fx = camera_first(tmp.path());
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .arg("import")
        .arg("--mocap")
        .arg(&fx.plan.mocap)
        .arg("--data")
        .arg(fx.plan.cameras.as_ref().unwrap())
        .args(["--cam", "0", "--out"])
        .arg(&fx.plan.out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("the dataset's layout"), "{stdout}");
    assert!(
        stdout.contains("subject  1: 3 trials, 180 marker frames, cameras [cam_0: 39]"),
        "{stdout}"
    );
    assert!(
        stderr.contains("1 × trial folder without frames"),
        "{stderr}"
    );
    let s = SessionFile::read(&fx.plan.out.join("subject_01")).unwrap();
    assert!(s.streams.iter().all(|e| e.folder != "cam_1"));
    assert!(!fx.plan.out.join("subject_01/cam_1").exists());
    let log = fs::read_to_string(fx.plan.out.join("import-warnings.log")).unwrap();
    assert!(
        log.contains("cam_0 subject 2 trial 18: no .jpg frames"),
        "{log}"
    );
    assert!(!log.contains("cam_1"), "cam_1 was not asked for: {log}");
}

/// The camera-first fixture, edited by `edit`, imported: the error's text. Also checks that
/// the failed import left no session and no partial folder for subject 1.
fn broken(edit: impl Fn(&CameraFirst)) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let fx = camera_first(tmp.path());
    edit(&fx);
    let e = import(&fx.plan).unwrap_err().to_string();
    let out = &fx.plan.out;
    assert!(!out.join("subject_01/session.toml").exists(), "{e}");
    assert!(!out.join(".subject_01.partial").exists(), "{e}");
    e
}

fn cam0_p1(fx: &CameraFirst) -> PathBuf {
    fx.plan.cameras.as_ref().unwrap().join("cam_0/P001")
}

fn edit_file(path: &Path, f: impl FnOnce(String) -> String) {
    let t = fs::read_to_string(path).unwrap();
    fs::write(path, f(t)).unwrap();
}

#[test]
fn a_bad_data_txt_cell_names_file_line_and_column() {
    let e = broken(|fx| {
        edit_file(&cam0_p1(fx).join("P001_Trial_017/data.txt"), |t| {
            t.replacen("\n", "\nabc ", 1)
        })
    });
    assert!(
        e.contains("P001_Trial_017/data.txt line 2: column 1 \"abc"),
        "{e}"
    );
}

#[test]
fn data_txt_times_going_back_are_refused() {
    let e = broken(|fx| {
        edit_file(&cam0_p1(fx).join("P001_Trial_017/data.txt"), |t| {
            let mut l: Vec<&str> = t.lines().collect();
            l.swap(1, 2);
            l.join("\n")
        })
    });
    assert!(e.contains("data.txt line 3: column 1"), "{e}");
    assert!(e.contains("goes back from"), "{e}");
}

#[test]
fn frames_and_stamps_that_do_not_pair_are_refused() {
    let e = broken(|fx| {
        edit_file(&cam0_p1(fx).join("P001_Trial_017/data.txt"), |t| {
            t.lines().take(FRAMES - 1).collect::<Vec<_>>().join("\n")
        })
    });
    assert!(
        e.contains("P001_Trial_017: 13 .jpg frames but 12 stamps in data.txt"),
        "{e}"
    );
}

#[test]
fn a_frame_missing_from_data_log_is_refused() {
    let e = broken(|fx| {
        edit_file(&cam0_p1(fx).join("data.log"), |t| {
            t.lines()
                .filter(|l| !l.ends_with("00000030"))
                .collect::<Vec<_>>()
                .join("\n")
        })
    });
    assert!(e.contains("00000030.jpg: frame 30 has no stamp in"), "{e}");
}

#[test]
fn a_bad_data_log_field_names_file_line_and_field() {
    let e = broken(|fx| edit_file(&cam0_p1(fx).join("data.log"), |t| format!("x 3\n{t}")));
    assert!(
        e.contains("P001/data.log line 1: field 1 \"x\" is not a time"),
        "{e}"
    );
}

#[test]
fn frames_without_any_stamp_file_are_refused() {
    let e = broken(|fx| fs::remove_file(cam0_p1(fx).join("data.log")).unwrap());
    assert!(e.contains("P001_Trial_019: no data.txt here and no"), "{e}");
    assert!(e.contains("the frames cannot be timed"), "{e}");
}

#[test]
fn a_file_that_is_not_a_jpeg_is_refused() {
    let e =
        broken(|fx| fs::write(cam0_p1(fx).join("P001_Trial_017/00000002.jpg"), "P6\n").unwrap());
    assert!(e.contains("00000002.jpg: is not a JPEG file"), "{e}");
}

#[test]
fn a_jpeg_that_does_not_decode_is_refused() {
    let e = broken(|fx| {
        let mut junk = vec![0xFF, 0xD8, 0xFF];
        junk.extend([7u8; 64]);
        fs::write(cam0_p1(fx).join("P001_Trial_018/00000013.jpg"), junk).unwrap()
    });
    assert!(e.contains("00000013.jpg"), "{e}");
    assert!(e.contains("could not decode"), "{e}");
}

#[test]
fn a_camera_whose_frame_size_changes_is_refused() {
    let e = broken(|fx| write_jpeg(&cam0_p1(fx).join("P001_Trial_018/00000013.jpg"), 32, 24, 0));
    assert!(
        e.contains("00000013.jpg: 32×24 frames, but the camera's first frame"),
        "{e}"
    );
}

#[test]
fn camera_trials_out_of_order_in_time_are_refused() {
    let e = broken(|fx| {
        let d = cam0_p1(fx).join("P001_Trial_018");
        let t = (0..FRAMES)
            .map(|j| format!("{:.6} {:08}\n", T0 - 5.0 + j as f64 / 22.0, FRAMES + j))
            .collect::<String>();
        fs::write(d.join("data.txt"), t).unwrap();
    });
    assert!(
        e.contains("trial 18 starts at") && e.contains("before the previous trial's last frame"),
        "{e}"
    );
}

#[test]
fn a_trial_folder_number_used_twice_is_refused() {
    let e = broken(|fx| {
        write_camera_trial(
            &cam0_p1(fx).join("P001_Trial_017_retake"),
            0,
            1,
            T0,
            (64, 48),
            true,
        );
    });
    assert!(e.contains("trial 17 also in"), "{e}");
}

#[test]
fn a_participant_number_used_twice_is_refused() {
    let e = broken(|fx| {
        fs::create_dir_all(fx.plan.cameras.as_ref().unwrap().join("cam_0/P1")).unwrap()
    });
    assert!(e.contains("participant 1 also in"), "{e}");
}

#[test]
fn a_camera_folder_that_is_a_dumper_folder_is_refused() {
    let e = broken(|fx| {
        let c = fx.plan.cameras.as_ref().unwrap().join("cam_5");
        fs::create_dir_all(&c).unwrap();
        fs::write(c.join("info.log"), "Type: Image;\nStamp: rx;\n").unwrap();
    });
    assert!(e.contains("cam_5: is a dumper folder"), "{e}");
}

#[test]
fn a_cameras_folder_in_neither_layout_is_refused() {
    let e = broken(|fx| {
        let d = fx.plan.cameras.as_ref().unwrap();
        fs::remove_dir_all(d).unwrap();
        fs::create_dir_all(d.join("misc")).unwrap();
    });
    assert!(e.contains("no camera folders found"), "{e}");
}

#[test]
fn a_leftover_subject_folder_is_refused_before_writing() {
    let tmp = tempfile::tempdir().unwrap();
    let fx = camera_first(tmp.path());
    fs::create_dir_all(fx.plan.out.join("subject_02")).unwrap();
    let e = import(&fx.plan).unwrap_err().to_string();
    assert!(
        e.contains("subject_02: exists but is not a finished session"),
        "{e}"
    );
    assert!(!fx.plan.out.join("subject_01").exists(), "nothing written");
}

#[test]
fn a_failed_subject_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let fx = camera_first(tmp.path());
    // Subject 2's MoCap file is bad: subject 1 is written, subject 2 not even in part.
    edit_file(&fx.plan.mocap.join("P002/P002_Trial_018.csv"), |t| {
        t.replacen("300.25", "3OO.25", 1)
    });
    let e = import(&fx.plan).unwrap_err().to_string();
    assert!(
        e.contains("P002_Trial_018.csv line 2: column mkr1_z \"3OO.25\" is not a number"),
        "{e}"
    );
    assert!(fx.plan.out.join("subject_01/session.toml").is_file());
    let left: Vec<String> = fs::read_dir(&fx.plan.out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, vec!["subject_01".to_string()]);
}

#[test]
fn participant_dumper_folders_and_empty_participants_in_the_camera_first_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let capture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/datadumper/images");
    // The real capture's frames are stamped 1600000000.000 … .090.
    write_trial(
        &root.join("mocap/P001"),
        "P001_Trial_017.csv",
        0,
        1600000000.0,
        20,
    );
    write_trial(
        &root.join("mocap/P002"),
        "P002_Trial_017.csv",
        0,
        1600000100.0,
        20,
    );
    let p1 = root.join("data/cam_0/P001");
    fs::create_dir_all(&p1).unwrap();
    for f in fs::read_dir(&capture).unwrap() {
        let f = f.unwrap().path();
        fs::copy(&f, p1.join(f.file_name().unwrap())).unwrap();
    }
    fs::create_dir_all(root.join("data/cam_0/P002")).unwrap();
    let mut plan = ImportPlan {
        mocap: root.join("mocap"),
        cameras: Some(root.join("data")),
        only_cameras: None,
        trials: None,
        out: root.join("out"),
    };
    let summary = import(&plan).unwrap();
    assert_eq!(summary.subjects[0].camera_frames.get(&0), Some(&3));
    assert_eq!(
        kinds(&summary),
        vec![WarningKind::NoTrialFolders {
            camera: 0,
            subject: 2
        }]
    );
    let dir = plan.out.join("subject_01");
    let s = SessionFile::read(&dir).unwrap();
    assert_eq!(s.stream(StreamKind::Camera).unwrap().port, "/src/i");
    assert_eq!(
        fs::read(dir.join("camera/00000002.ppm")).unwrap(),
        fs::read(capture.join("00000002.ppm")).unwrap()
    );
    plan.out = root.join("out2");
    plan.only_cameras = Some(vec![3]);
    let e = import(&plan).unwrap_err().to_string();
    assert!(
        e.contains("none of the cameras asked for (--cam) is here"),
        "{e}"
    );
    fs::create_dir_all(root.join("data/cam_4")).unwrap();
    plan.only_cameras = None;
    let e = import(&plan).unwrap_err().to_string();
    assert!(e.contains("cam_4: no participant folders"), "{e}");
}

// ---- The subject-first layout: dumper folders per subject (a real yarpdatadumper capture).

fn subject_first(root: &Path) -> ImportPlan {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let mocap = root.join("mocap");
    for (s, t0) in [(1, 1600000100.0), (2, 1600003600.0)] {
        let d = mocap.join(format!("P{s}"));
        write_trial(&d, "trial_17.csv", 0, t0, 5);
        write_trial(&d, "trial_18.csv", 5, t0 + 7.0, 4);
    }
    // Subject 1's iCub camera: the real dumper capture; subject 2's folder is empty.
    fs::create_dir_all(root.join("cameras/P2")).unwrap();
    let cam = root.join("cameras/P1/cam_0");
    fs::create_dir_all(&cam).unwrap();
    for f in fs::read_dir(data.join("datadumper/images")).unwrap() {
        let f = f.unwrap().path();
        fs::copy(&f, cam.join(f.file_name().unwrap())).unwrap();
    }
    ImportPlan {
        mocap,
        cameras: Some(root.join("cameras")),
        only_cameras: None,
        trials: Some(data.join("trial-sequence.csv")),
        out: root.join("out"),
    }
}

#[test]
fn the_subject_first_layout_becomes_sessions() {
    let tmp = tempfile::tempdir().unwrap();
    let plan = subject_first(tmp.path());
    let summary = import(&plan).unwrap();
    assert_eq!(summary.camera_layout, Some(CameraLayout::SubjectFirst));
    let reports = &summary.subjects;
    assert_eq!(reports.len(), 2);
    assert_eq!(reports[0].mocap_frames, 9);
    assert_eq!(reports[0].camera_frames.get(&0), Some(&3));
    // Subject 2 has no camera folder, and the trial files leave 7 s between them: said, not
    // silently dropped.
    let got = kinds(&summary);
    assert_eq!(got.len(), 3, "{got:?}");
    assert_eq!(got[0], WarningKind::NoCameraFolders { subject: 2 });
    for (g, subject) in got[1..].iter().zip([1, 2]) {
        let WarningKind::TrialGap {
            subject: s,
            previous: 17,
            trial: 18,
            gap_s,
        } = g
        else {
            panic!("{g:?}")
        };
        assert_eq!(*s, subject);
        assert!((gap_s - 6.96).abs() < 1e-6, "{gap_s}");
    }

    let dir = plan.out.join("subject_01");
    let s = SessionFile::read(&dir).unwrap();
    s.check_folders(&dir).unwrap();
    let Source::Import { camera_layout, .. } = &s.source else {
        panic!()
    };
    assert_eq!(*camera_layout, Some(CameraLayout::SubjectFirst));
    assert_eq!(
        s.trials.iter().map(|t| t.trial).collect::<Vec<_>>(),
        vec![17, 18]
    );
    assert_eq!(s.stream(StreamKind::Camera).unwrap().port, "/src/i");
    let mocap = DumpFolder::read(&dir.join("mocap")).unwrap();
    assert_eq!(mocap.info.stamp_mode, StampMode::Tx);
    assert_eq!(mocap.entries.len(), 9);
    let e = &mocap.entries[6]; // trial 18, row 1
    assert_eq!(e.seq, 6);
    assert!((e.time - (1600000107.01)).abs() < 1e-6);
    let Payload::Bottle(b) = &e.payload else {
        panic!()
    };
    let v: Vec<f64> = b.iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(v.len(), 60);
    assert_eq!(&v[0..4], &[101.0, 200.5, 300.25, 0.0]);
    assert_eq!(v[15], 1.0, "marker 4 occluded on odd rows");
    // Key presses at the start of each trial file and after the last sample.
    let keys = DumpFolder::read(&dir.join("keys")).unwrap();
    let times: Vec<f64> = keys.entries.iter().map(|e| e.time).collect();
    assert_eq!(times.len(), 3);
    assert!((times[1] - 1600000107.0).abs() < 1e-6);
    // Camera frames are copied unchanged, tags and stamps kept.
    let cam = DumpFolder::read(&dir.join("camera")).unwrap();
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/datadumper/images");
    for f in [
        "00000000.ppm",
        "00000001.ppm",
        "00000002.ppm",
        "data.log",
        "info.log",
    ] {
        assert_eq!(
            fs::read(dir.join("camera").join(f)).unwrap(),
            fs::read(real.join(f)).unwrap(),
            "{f}"
        );
    }
    assert_eq!(cam.entries.len(), 3);
    let s2 = SessionFile::read(&plan.out.join("subject_02")).unwrap();
    assert!(s2.stream(StreamKind::Camera).is_none());
    let e = import(&plan).unwrap_err().to_string();
    assert!(e.contains("already holds a session"), "{e}");
    // Without even an empty folder, the subject is still named.
    fs::remove_dir(plan.cameras.as_ref().unwrap().join("P2")).unwrap();
    let plan = ImportPlan {
        out: tmp.path().join("out2"),
        ..plan
    };
    let got = kinds(&import(&plan).unwrap());
    assert_eq!(
        got[2],
        WarningKind::NoCameraSubject {
            camera: None,
            subject: 2
        }
    );
}

fn broken_mocap(edit: impl Fn(&Path)) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let plan = subject_first(tmp.path());
    edit(&plan.mocap);
    let e = import(&plan).unwrap_err().to_string();
    assert!(!plan.out.join("subject_01/session.toml").exists(), "{e}");
    e
}

fn p1(m: &Path, f: &str) -> PathBuf {
    m.join("P1").join(f)
}

#[test]
fn csv_errors_name_file_line_and_column() {
    let e = broken_mocap(|m| {
        edit_file(&p1(m, "trial_17.csv"), |t| {
            let mut lines: Vec<String> = t.lines().map(String::from).collect();
            let mut cells: Vec<String> = lines[2].split(", ").map(String::from).collect();
            cells[2 + 4 + 1] = "abc".into(); // mkr2_y
            lines[2] = cells.join(", ");
            lines.join("\n")
        })
    });
    assert!(
        e.contains("trial_17.csv line 3: column mkr2_y \"abc\" is not a number"),
        "{e}"
    );
    let e = broken_mocap(|m| {
        edit_file(&p1(m, "trial_18.csv"), |t| {
            t.replacen("mkr3_z", "mkr3_w", 1)
        })
    });
    assert!(
        e.contains("trial_18.csv line 1: column 13 is \"mkr3_w\", expected \"mkr3_z\""),
        "{e}"
    );
    let e = broken_mocap(|m| edit_file(&p1(m, "trial_18.csv"), |t| t + "12, 1.0\n"));
    assert!(
        e.contains("trial_18.csv line 6: 2 columns, expected 62"),
        "{e}"
    );
    let e =
        broken_mocap(|m| edit_file(&p1(m, "trial_17.csv"), |t| t.replacen(", 0, ", ", 2, ", 1)));
    assert!(
        e.contains("line 2: column mkr1_visibility \"2\" is not 0 or 1"),
        "{e}"
    );
    let e = broken_mocap(|m| fs::rename(p1(m, "trial_18.csv"), p1(m, "trial_99.csv")).unwrap());
    assert!(
        e.contains("trial_99.csv: trial 99 is not in the trial table"),
        "{e}"
    );
    let e = broken_mocap(|m| {
        fs::copy(p1(m, "trial_18.csv"), p1(m, "trial18.csv"))
            .map(|_| ())
            .unwrap()
    });
    assert!(e.contains("trial 18 of subject 1 also in"), "{e}");
    let e = broken_mocap(|m| fs::write(p1(m, "trial_18.csv"), header() + "\n").unwrap());
    assert!(e.contains("trial_18.csv: no samples"), "{e}");
}

#[test]
fn mocap_trials_overlapping_in_time_are_refused() {
    let e = broken_mocap(|m| write_trial(&m.join("P1"), "trial_18.csv", 5, 1600000100.02, 4));
    assert!(
        e.contains("trial_18.csv: trial 18 starts at")
            && e.contains("before the previous trial ends"),
        "{e}"
    );
}

#[test]
fn mocap_folders_without_csv_files_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let m = tmp.path().join("mocap");
    fs::create_dir_all(m.join("P1")).unwrap();
    let plan = ImportPlan {
        mocap: m,
        cameras: None,
        only_cameras: None,
        trials: None,
        out: tmp.path().join("out"),
    };
    let e = import(&plan).unwrap_err().to_string();
    assert!(e.contains("no MoCap CSV files found"), "{e}");
}

#[test]
fn csv_files_without_numbers_are_numbered_in_name_order() {
    // loadMocap.m's convention: the i-th file of a participant is trial i.
    let tmp = tempfile::tempdir().unwrap();
    let m = tmp.path().join("mocap");
    write_trial(&m.join("P04"), "a.csv", 0, T0, 3);
    write_trial(&m.join("P04"), "b.csv", 3, T0 + 5.0, 3);
    let plan = ImportPlan {
        mocap: m,
        cameras: None,
        only_cameras: None,
        trials: None,
        out: tmp.path().join("out"),
    };
    let summary = import(&plan).unwrap();
    assert_eq!(summary.subjects[0].subject, 4);
    let s = SessionFile::read(&plan.out.join("subject_04")).unwrap();
    assert_eq!(
        s.trials.iter().map(|t| t.trial).collect::<Vec<_>>(),
        vec![1, 2]
    );
}

mod never_panics {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        /// Arbitrary text, and a valid file with one byte changed, give rows or an error.
        #[test]
        fn mocap_csv(text in ".{0,400}", at in 0usize..4000, byte in any::<u8>()) {
            let _ = parse_mocap_csv(&text, Path::new("t.csv"));
            let mut valid = header() + "\n" + &row(1, T0, 1) + "\n" + &row(2, T0 + 0.01, 2);
            let i = at % valid.len();
            if valid.is_char_boundary(i) && valid.is_char_boundary(i + 1) {
                valid.replace_range(i..i + 1, &char::from(byte % 128).to_string());
            }
            let _ = parse_mocap_csv(&valid, Path::new("t.csv"));
        }

        #[test]
        fn data_txt(text in "[0-9 .,eE+\\-\n\tax]{0,300}") {
            if let Ok(rows) = parse_data_txt(&text, Path::new("data.txt")) {
                prop_assert!(rows.windows(2).all(|w| w[0].time <= w[1].time));
            }
        }
    }
}
