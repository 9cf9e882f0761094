//! The dataset's camera folders, in either layout (see the module docs of [`super`]): found,
//! timed and written as one dumper image stream per camera and subject.

use super::{numbers_in, sorted_entries, ImportError, ImportWarning, WarningKind};
use crate::session::dumper::{
    self, DumpFolder, DumpOptions, DumpType, DumpWriter, Payload, StampMode,
};
use crate::session::format::CameraLayout;
use std::collections::BTreeMap;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use yarp_proto::image::PixelCode;
use yarp_proto::stamp::Stamp;

/// Where one camera's frames of one subject come from.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraSource {
    /// `yarpdatadumper` folders (`info.log`, `data.log`, frames), merged in time order.
    Dumps(Vec<PathBuf>),
    /// A participant folder of the camera-first layout: trial number → trial folder.
    Trials {
        /// The participant folder (`<data>/cam_<K>/<participant>/`).
        dir: PathBuf,
        /// Its trial folders by trial number.
        trials: BTreeMap<u32, PathBuf>,
    },
}

/// The camera folders found under `--cameras`.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraIndex {
    /// The folder given (`--cameras`).
    pub root: PathBuf,
    /// Which layout the folder has.
    pub layout: CameraLayout,
    /// The cameras present (after `--cam`), whether or not every subject has them.
    pub cameras: Vec<u32>,
    /// Subject → camera number → source.
    pub subjects: BTreeMap<u32, BTreeMap<u32, CameraSource>>,
    /// The `cam_<K>` folders (camera-first layout).
    pub camera_dirs: BTreeMap<u32, PathBuf>,
    /// Where each subject's camera data sits, for warnings (one folder per camera in the
    /// camera-first layout, the subject folder in the subject-first one).
    pub folders: BTreeMap<u32, Vec<(Option<u32>, PathBuf)>>,
}

fn camera_number(name: &str) -> Option<u32> {
    name.strip_prefix("cam_")?.parse().ok()
}

fn is_hidden(p: &Path) -> bool {
    p.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with('.'))
}

fn name_of(p: &Path) -> &str {
    p.file_name().and_then(|n| n.to_str()).unwrap_or("")
}

fn subdirs(dir: &Path) -> Result<Vec<PathBuf>, ImportError> {
    Ok(sorted_entries(dir)?
        .into_iter()
        .filter(|p| p.is_dir() && !is_hidden(p))
        .collect())
}

/// Numbers the sub-folders of `dir` by `pick` of the numbers in their names (first for
/// participants, last for trials); a folder without a number is a warning, a number used twice
/// an error.
fn numbered_subdirs(
    dir: &Path,
    pick: fn(&[u32]) -> Option<u32>,
    what: &str,
    warnings: &mut Vec<ImportWarning>,
) -> Result<BTreeMap<u32, PathBuf>, ImportError> {
    let mut out = BTreeMap::new();
    for p in subdirs(dir)? {
        let Some(n) = pick(&numbers_in(name_of(&p))) else {
            warnings.push(ImportWarning {
                path: p,
                kind: WarningKind::UnnumberedFolder,
            });
            continue;
        };
        if let Some(other) = out.insert(n, p.clone()) {
            return Err(ImportError::Layout {
                path: p,
                detail: format!("{what} {n} also in {}", other.display()),
            });
        }
    }
    Ok(out)
}

fn first(v: &[u32]) -> Option<u32> {
    v.first().copied()
}

fn last(v: &[u32]) -> Option<u32> {
    v.last().copied()
}

/// Finds the camera folders under `dir` and which layout they follow; `only` keeps the listed
/// camera numbers.
pub fn discover(
    dir: &Path,
    only: Option<&[u32]>,
    warnings: &mut Vec<ImportWarning>,
) -> Result<CameraIndex, ImportError> {
    let keep = |k: u32| only.is_none_or(|o| o.contains(&k));
    let top = subdirs(dir)?;
    let cams: Vec<(u32, PathBuf)> = top
        .iter()
        .filter_map(|p| Some((camera_number(name_of(p))?, p.clone())))
        .collect();
    let mut index = CameraIndex {
        root: dir.to_path_buf(),
        layout: if cams.is_empty() {
            CameraLayout::SubjectFirst
        } else {
            CameraLayout::CameraFirst
        },
        cameras: Vec::new(),
        subjects: BTreeMap::new(),
        camera_dirs: BTreeMap::new(),
        folders: BTreeMap::new(),
    };
    if cams.is_empty() {
        // Subject first: <dir>/<subject>/…/cam_<K>/ dumper folders.
        let subjects = numbered_subdirs(dir, first, "subject", warnings)?;
        if subjects.is_empty() {
            return Err(ImportError::Layout {
                path: dir.to_path_buf(),
                detail: "no camera folders found: expected cam_<K>/<participant>/<trial>/ \
                         (the dataset's layout) or <subject>/…/cam_<K>/ dumper folders"
                    .into(),
            });
        }
        for (s, sdir) in subjects {
            let found = find_camera_folders(&sdir)?;
            if found.is_empty() {
                warnings.push(ImportWarning {
                    path: sdir.clone(),
                    kind: WarningKind::NoCameraFolders { subject: s },
                });
            }
            let mut cams = BTreeMap::new();
            for (k, folders) in found.into_iter().filter(|(k, _)| keep(*k)) {
                cams.insert(k, CameraSource::Dumps(folders));
                if !index.cameras.contains(&k) {
                    index.cameras.push(k);
                }
            }
            index.folders.entry(s).or_default().push((None, sdir));
            index.subjects.insert(s, cams);
        }
        index.cameras.sort_unstable();
    } else {
        discover_camera_first(&mut index, &top, cams, keep, warnings)?;
    }
    if index.cameras.is_empty() && only.is_some() {
        return Err(ImportError::Layout {
            path: dir.to_path_buf(),
            detail: "none of the cameras asked for (--cam) is here".into(),
        });
    }
    Ok(index)
}

/// The camera-first half of [`discover`]: `<dir>/cam_<K>/<participant>/<trial>/` (or a dumper
/// folder per participant).
fn discover_camera_first(
    index: &mut CameraIndex,
    top: &[PathBuf],
    cams: Vec<(u32, PathBuf)>,
    keep: impl Fn(u32) -> bool,
    warnings: &mut Vec<ImportWarning>,
) -> Result<(), ImportError> {
    for p in top.iter().filter(|p| camera_number(name_of(p)).is_none()) {
        warnings.push(ImportWarning {
            path: p.clone(),
            kind: WarningKind::NotACameraFolder,
        });
    }
    for (k, cdir) in cams.into_iter().filter(|(k, _)| keep(*k)) {
        if cdir.join("info.log").is_file() {
            return Err(ImportError::Layout {
                path: cdir,
                detail: "is a dumper folder; in the dataset's layout cam_<K> holds one folder \
                         per participant (and --cameras names the folder that holds cam_<K>)"
                    .into(),
            });
        }
        let participants = numbered_subdirs(&cdir, first, "participant", warnings)?;
        if participants.is_empty() {
            return Err(ImportError::Layout {
                path: cdir,
                detail: "no participant folders".into(),
            });
        }
        index.cameras.push(k);
        index.camera_dirs.insert(k, cdir.clone());
        for (s, pdir) in participants {
            index
                .folders
                .entry(s)
                .or_default()
                .push((Some(k), pdir.clone()));
            let trials = numbered_subdirs(&pdir, last, "trial", warnings)?;
            let source = if !trials.is_empty() {
                CameraSource::Trials { dir: pdir, trials }
            } else if pdir.join("info.log").is_file() && pdir.join("data.log").is_file() {
                // A participant's whole recording as one dumper folder.
                CameraSource::Dumps(vec![pdir])
            } else {
                warnings.push(ImportWarning {
                    path: pdir,
                    kind: WarningKind::NoTrialFolders {
                        camera: k,
                        subject: s,
                    },
                });
                continue;
            };
            index.subjects.entry(s).or_default().insert(k, source);
        }
    }
    Ok(())
}

/// The camera dumper folders of one subject (subject-first layout): camera number → folders
/// (sorted by path), `cam_<K>` folders with a `data.log` up to three levels below.
pub fn find_camera_folders(subject_dir: &Path) -> Result<BTreeMap<u32, Vec<PathBuf>>, ImportError> {
    let mut out: BTreeMap<u32, Vec<PathBuf>> = BTreeMap::new();
    let mut stack = vec![(subject_dir.to_path_buf(), 0usize)];
    while let Some((dir, depth)) = stack.pop() {
        for p in subdirs(&dir)? {
            match camera_number(name_of(&p)) {
                Some(k) if p.join("data.log").is_file() => out.entry(k).or_default().push(p),
                _ if depth < 3 => stack.push((p, depth + 1)),
                _ => {}
            }
        }
    }
    for v in out.values_mut() {
        v.sort();
    }
    Ok(out)
}

/// The stream folder name and port of camera `k` in a session.
pub fn stream_names(k: u32) -> (String, String) {
    if k == 0 {
        (
            "camera".into(),
            crate::experiment::ports::CAMERA_PORT.to_string(),
        )
    } else {
        (format!("cam_{k}"), format!("/cam_{k}"))
    }
}

/// Merges dumper folders of one camera into `target`, frames in time order (copied unchanged,
/// tags and stamps kept); returns the frame count and the first source port seen.
pub fn merge_dumps(
    folders: &[PathBuf],
    target: &Path,
) -> Result<(usize, Option<String>), ImportError> {
    let mut parts = Vec::new();
    for f in folders {
        parts.push(DumpFolder::read(f)?);
    }
    let kind = parts[0].info.kind;
    let mode = parts[0].info.stamp_mode;
    for p in &parts[1..] {
        if p.info.kind != kind || p.info.stamp_mode != mode {
            return Err(ImportError::Layout {
                path: p.dir.clone(),
                detail: format!("type/stamp mode differs from {}", parts[0].dir.display()),
            });
        }
    }
    if !kind.is_image() {
        return Err(ImportError::Layout {
            path: parts[0].dir.clone(),
            detail: "a camera folder must hold images".into(),
        });
    }
    let (tx_time, rx_time) = match mode {
        StampMode::TxRx => (true, true),
        StampMode::Tx => (true, false),
        StampMode::Rx => (false, false),
    };
    let mut w = DumpWriter::create_at(
        target,
        DumpOptions {
            kind,
            tx_time,
            rx_time,
            overwrite: true,
        },
    )?;
    let port = parts
        .iter()
        .find_map(|p| p.info.source_port().map(str::to_string));
    let mut events: Vec<_> = parts
        .iter()
        .flat_map(|p| p.info.events.iter().cloned())
        .collect();
    events.sort_by(|a, b| a.time.total_cmp(&b.time));
    for e in &events {
        w.connection(e.time, &e.port, e.connected)?;
    }
    let mut all: Vec<(&DumpFolder, &dumper::Entry)> = parts
        .iter()
        .flat_map(|p| p.entries.iter().map(move |e| (p, e)))
        .collect();
    all.sort_by(|a, b| a.1.time.total_cmp(&b.1.time));
    for (folder, e) in &all {
        let Payload::Image { file, code } = &e.payload else {
            continue;
        };
        let rx = e.rx_time(mode).unwrap_or(e.time);
        let env = (e.seq >= 0).then(|| Stamp::new(e.seq, e.time));
        w.copy_image_file(env, rx, &folder.dir.join(file), *code)?;
    }
    w.finish()?;
    Ok((all.len(), port))
}

fn is_jpeg(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"))
}

fn has_image_extension(token: &str) -> bool {
    let lower = token.to_ascii_lowercase();
    [".jpg", ".jpeg", ".ppm", ".pgm", ".png"]
        .iter()
        .any(|e| lower.ends_with(e))
}

/// The fields of one line of a text table (`data.txt`, a participant's `data.log`): separated
/// by white space or commas, as MATLAB's `importdata` splits them.
fn fields(line: &str) -> impl Iterator<Item = &str> {
    line.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|f| !f.is_empty())
}

fn parse_time(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|t| t.is_finite())
}

/// One stamp of a trial folder's `data.txt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampLine {
    /// 1-based line in the file.
    pub line: usize,
    /// Column 1: the YARP time, seconds.
    pub time: f64,
}

/// Parses a trial folder's `data.txt`: one line per frame, column 1 the YARP time (what
/// `createVideo.m` reads: `log(:,1)`); further columns are not used. Blank lines are skipped;
/// times must not go back.
pub fn parse_data_txt(text: &str, path: &Path) -> Result<Vec<StampLine>, ImportError> {
    let mut out: Vec<StampLine> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let Some(first) = fields(raw).next() else {
            continue;
        };
        let err = |detail: String| ImportError::Csv {
            path: path.to_path_buf(),
            line,
            detail,
        };
        let time = parse_time(first.trim_start_matches('\u{feff}'))
            .ok_or_else(|| err(format!("column 1 {first:?} is not a time")))?;
        if let Some(prev) = out.last() {
            if time < prev.time {
                return Err(err(format!(
                    "column 1 {time} goes back from {} (line {})",
                    prev.time, prev.line
                )));
            }
        }
        out.push(StampLine { line, time });
    }
    Ok(out)
}

/// A participant folder's `data.log`: frame number → (time, line).
pub type FrameTimes = BTreeMap<u64, (f64, usize)>;

/// Parses a participant folder's `data.log` (what `loadTimestampsCameras.m` reads: column 1 of
/// `importdata('data.log')`, the YARP time of every frame of the participant). Three forms:
/// - with an `info.log` beside it, a real `yarpdatadumper` log, read as such; the frame number
///   is the number in the frame's file name;
/// - lines holding an image file name (`SEQ TIME … 00000583.jpg …`): the dumper's form without
///   its `info.log`; the time is field 2;
/// - numbers only: field 1 the time, field 2 (when an integer) the frame number, else the
///   frame number is the line's index (0 for the first), as the dumper numbers its files.
pub fn parse_participant_log(dir: &Path) -> Result<FrameTimes, ImportError> {
    let path = dir.join("data.log");
    let info_path = dir.join("info.log");
    let text = fs::read_to_string(&path).map_err(super::io(&path))?;
    let mut out = FrameTimes::new();
    let mut insert = |n: u64, t: f64, line: usize, file: Option<&str>| {
        if let Some((_, other)) = out.insert(n, (t, line)) {
            return Err(ImportError::Csv {
                path: path.clone(),
                line,
                detail: format!(
                    "frame {n}{} is also on line {other}",
                    file.map(|f| format!(" ({f})")).unwrap_or_default()
                ),
            });
        }
        Ok(())
    };
    if info_path.is_file() {
        let info_text = fs::read_to_string(&info_path).map_err(super::io(&info_path))?;
        let info = dumper::parse_info(&info_text, &info_path)?;
        for e in dumper::parse_data(&text, info.kind, info.stamp_mode, &path)? {
            let Payload::Image { file, .. } = &e.payload else {
                continue;
            };
            let n = frame_number(file).ok_or_else(|| ImportError::Csv {
                path: path.clone(),
                line: e.line,
                detail: format!("image file {file:?} has no frame number"),
            })?;
            let t = if e.seq >= 0 {
                e.time
            } else {
                e.rx_time(info.stamp_mode).unwrap_or(e.time)
            };
            insert(n, t, e.line, Some(file))?;
        }
        return Ok(out);
    }
    let mut index = 0u64;
    let mut dumper_form: Option<bool> = None;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let f: Vec<&str> = fields(raw).collect();
        if f.is_empty() {
            continue;
        }
        let err = |detail: String| ImportError::Csv {
            path: path.clone(),
            line,
            detail,
        };
        let file = f.iter().position(|t| has_image_extension(t));
        let is_dumper = *dumper_form.get_or_insert(file.is_some());
        if is_dumper {
            let (n, t, k) = dumper_line(&f, file).map_err(err)?;
            insert(n, t, line, Some(f[k]))?;
        } else {
            let (n, t) = numbers_line(&f, index).map_err(err)?;
            insert(n, t, line, None)?;
        }
        index += 1;
    }
    Ok(out)
}

/// A `data.log` line in the dumper's form (`SEQ TIME … 00000583.jpg …`, the image file name
/// at field `file`): its frame number, time and file field; or what is wrong with it.
fn dumper_line(f: &[&str], file: Option<usize>) -> Result<(u64, f64, usize), String> {
    let Some(k) = file else {
        return Err("no image file name (the lines above name one)".to_string());
    };
    if f[0].parse::<i64>().is_err() {
        return Err(format!("field 1 {:?} is not a sequence number", f[0]));
    }
    let t = f
        .get(1)
        .filter(|_| k > 1)
        .and_then(|s| parse_time(s))
        .ok_or_else(|| {
            format!(
                "field 2 {:?} is not a time",
                f.get(1).copied().unwrap_or("")
            )
        })?;
    let n =
        frame_number(f[k]).ok_or_else(|| format!("image file {:?} has no frame number", f[k]))?;
    Ok((n, t, k))
}

/// A `data.log` line of numbers only (the time, then the frame number or none, when it is the
/// line's `index`): its frame number and time; or what is wrong with it.
fn numbers_line(f: &[&str], index: u64) -> Result<(u64, f64), String> {
    let t = parse_time(f[0]).ok_or_else(|| format!("field 1 {:?} is not a time", f[0]))?;
    let n = match f.get(1) {
        Some(s) => s
            .parse::<u64>()
            .map_err(|_| format!("field 2 {s:?} is not a frame number"))?,
        None => index,
    };
    Ok((n, t))
}

/// The number in a frame file's name (`00000583.jpg` → 583).
fn frame_number(file: &str) -> Option<u64> {
    let stem = Path::new(file).file_stem()?.to_str()?;
    numbers_in(stem).last().map(|&n| n as u64)
}

/// One frame to import: its file and its time.
#[derive(Clone, Debug, PartialEq)]
pub struct TimedFrame {
    /// The `.jpg` file.
    pub file: PathBuf,
    /// Its YARP time, seconds.
    pub time: f64,
}

/// The frames of one trial folder, in name order (by the number in the name when every name
/// has one), timed by `data.txt` (n-th line ↔ n-th frame, as `createVideo.m` and
/// `animatedPlot.m` pair them) or, without a `data.txt`, by the participant's `data.log`
/// (looked up by frame number; `log` is filled on first use). `None` (and a warning) for a
/// folder without frames.
pub fn read_trial_folder(
    dir: &Path,
    participant: &Path,
    log: &mut Option<FrameTimes>,
    ids: (u32, u32, u32),
    warnings: &mut Vec<ImportWarning>,
) -> Result<Option<Vec<TimedFrame>>, ImportError> {
    let (camera, subject, trial) = ids;
    let mut frames = Vec::new();
    let mut data_txt = None;
    for p in sorted_entries(dir)? {
        let name = name_of(&p);
        if p.is_file() && is_jpeg(&p) {
            frames.push(p);
        } else if p.is_file() && name.eq_ignore_ascii_case("data.txt") {
            data_txt = Some(p);
        } else if !is_hidden(&p) {
            warnings.push(ImportWarning {
                path: p,
                kind: WarningKind::UnexpectedFile,
            });
        }
    }
    if frames.is_empty() {
        warnings.push(ImportWarning {
            path: dir.to_path_buf(),
            kind: WarningKind::NoFrames {
                camera,
                subject,
                trial,
            },
        });
        return Ok(None);
    }
    let numbers: Option<Vec<u64>> = frames.iter().map(|f| frame_number(name_of(f))).collect();
    if let Some(numbers) = &numbers {
        let mut pairs: Vec<(u64, PathBuf)> = numbers.iter().copied().zip(frames).collect();
        pairs.sort();
        frames = pairs.into_iter().map(|(_, f)| f).collect();
    }
    let timed: Vec<TimedFrame> = if let Some(txt) = data_txt {
        let text = fs::read_to_string(&txt).map_err(super::io(&txt))?;
        let stamps = parse_data_txt(&text, &txt)?;
        if stamps.len() != frames.len() {
            return Err(ImportError::Layout {
                path: dir.to_path_buf(),
                detail: format!(
                    "{} .jpg frames but {} stamps in data.txt: frames and stamps are paired \
                     in order, so they must be as many",
                    frames.len(),
                    stamps.len()
                ),
            });
        }
        frames
            .into_iter()
            .zip(stamps)
            .map(|(file, s)| TimedFrame { file, time: s.time })
            .collect()
    } else {
        time_by_participant_log(dir, participant, log, frames)?
    };
    Ok(Some(timed))
}

/// Times a trial folder's frames by the participant's `data.log` (looked up by the number in
/// each frame's name; `log` is filled on first use).
fn time_by_participant_log(
    dir: &Path,
    participant: &Path,
    log: &mut Option<FrameTimes>,
    frames: Vec<PathBuf>,
) -> Result<Vec<TimedFrame>, ImportError> {
    let log_path = participant.join("data.log");
    if !log_path.is_file() {
        return Err(ImportError::Layout {
            path: dir.to_path_buf(),
            detail: format!(
                "no data.txt here and no {}: the frames cannot be timed",
                log_path.display()
            ),
        });
    }
    if log.is_none() {
        *log = Some(parse_participant_log(participant)?);
    }
    let times = log.as_ref().expect("just filled");
    let mut out = Vec::with_capacity(frames.len());
    for file in frames {
        let n = frame_number(name_of(&file)).ok_or_else(|| ImportError::Layout {
            path: file.clone(),
            detail: "no data.txt in its folder and no frame number in its name to look \
                     up in the participant's data.log"
                .into(),
        })?;
        let &(time, _) = times.get(&n).ok_or_else(|| ImportError::Layout {
            path: file.clone(),
            detail: format!("frame {n} has no stamp in {}", log_path.display()),
        })?;
        if let Some(prev) = out.last() {
            let prev: &TimedFrame = prev;
            if time < prev.time {
                return Err(ImportError::Layout {
                    path: file.clone(),
                    detail: format!(
                        "its stamp {time} in {} goes back from {} of {}",
                        log_path.display(),
                        prev.time,
                        prev.file.display()
                    ),
                });
            }
        }
        out.push(TimedFrame { file, time });
    }
    Ok(out)
}

/// Checks that `file` starts like a JPEG (the SOI marker), without decoding it.
fn check_jpeg(file: &Path) -> Result<(), ImportError> {
    let mut head = [0u8; 3];
    let mut f = fs::File::open(file).map_err(super::io(file))?;
    let n = f.read(&mut head).map_err(super::io(file))?;
    if n < 3 || head != [0xFF, 0xD8, 0xFF] {
        return Err(ImportError::Layout {
            path: file.to_path_buf(),
            detail: "is not a JPEG file (no FF D8 FF at its start)".into(),
        });
    }
    Ok(())
}

/// Writes one camera of one subject from its trial folders into `target` (an `image_jpg` dumper
/// folder, `Stamp: tx;`, frames copied unchanged); `mocap` is the subject's MoCap trials, trial
/// number → (first, last) sample time. Returns the frame count and the port named
/// in `info.log`, or `None` when no frame was found (no folder is then written).
pub fn write_trial_frames(
    camera: u32,
    subject: u32,
    participant: &Path,
    trials: &BTreeMap<u32, PathBuf>,
    mocap: &BTreeMap<u32, (f64, f64)>,
    target: &Path,
    warnings: &mut Vec<ImportWarning>,
) -> Result<Option<(usize, String)>, ImportError> {
    let (_, port) = stream_names(camera);
    let mut log: Option<FrameTimes> = None;
    let mut parts: Vec<(u32, Vec<TimedFrame>)> = Vec::new();
    for (&trial, tdir) in trials {
        if !mocap.contains_key(&trial) {
            warnings.push(ImportWarning {
                path: tdir.clone(),
                kind: WarningKind::NoMocapTrial {
                    camera,
                    subject,
                    trial,
                },
            });
            continue;
        }
        let ids = (camera, subject, trial);
        if let Some(frames) = read_trial_folder(tdir, participant, &mut log, ids, warnings)? {
            parts.push((trial, frames));
        }
    }
    for &trial in mocap.keys() {
        if !trials.contains_key(&trial) {
            warnings.push(ImportWarning {
                path: participant.to_path_buf(),
                kind: WarningKind::NoCameraTrial {
                    camera,
                    subject,
                    trial,
                },
            });
        }
    }
    if parts.is_empty() {
        return Ok(None);
    }
    let ids = (camera, subject);
    let code = check_trial_frames(&parts, mocap, participant, ids, warnings)?;
    let count = write_frames(target, &port, &parts, code)?;
    Ok(Some((count, port)))
}

/// Checks everything before the folder is written: the frames' order across trials, the image
/// size (from each trial's first frame), each file's JPEG signature; warns about trials whose
/// frames do not overlap their MoCap span. The pixel code to write.
fn check_trial_frames(
    parts: &[(u32, Vec<TimedFrame>)],
    mocap: &BTreeMap<u32, (f64, f64)>,
    participant: &Path,
    (camera, subject): (u32, u32),
    warnings: &mut Vec<ImportWarning>,
) -> Result<PixelCode, ImportError> {
    let first_frames = &parts[0].1;
    let probe = dumper::load_image_file(&first_frames[0].file)?;
    let size = (probe.width, probe.height);
    let code = if probe.code == PixelCode::MONO {
        PixelCode::MONO
    } else {
        PixelCode::RGB
    };
    let mut prev: Option<&TimedFrame> = None;
    for (trial, frames) in parts {
        let img = dumper::load_image_file(&frames[0].file)?;
        if (img.width, img.height) != size {
            return Err(ImportError::Layout {
                path: frames[0].file.clone(),
                detail: format!(
                    "{}×{} frames, but the camera's first frame ({}) is {}×{}",
                    img.width,
                    img.height,
                    first_frames[0].file.display(),
                    size.0,
                    size.1
                ),
            });
        }
        if let Some(p) = prev {
            if frames[0].time < p.time {
                return Err(ImportError::Layout {
                    path: frames[0].file.clone(),
                    detail: format!(
                        "trial {trial} starts at {} before the previous trial's last frame \
                         ({}, {})",
                        frames[0].time,
                        p.time,
                        p.file.display()
                    ),
                });
            }
        }
        prev = frames.last();
        for f in frames {
            check_jpeg(&f.file)?;
        }
        let span = mocap[trial];
        let (a, b) = (frames[0].time, frames[frames.len() - 1].time);
        if b < span.0 || a > span.1 {
            warnings.push(ImportWarning {
                path: frames[0].file.parent().unwrap_or(participant).to_path_buf(),
                kind: WarningKind::NoOverlap {
                    camera,
                    subject,
                    trial: *trial,
                    frames: (a, b),
                    mocap: span,
                },
            });
        }
    }
    Ok(code)
}

/// Writes the checked frames into `target` as an `image_jpg` dumper folder; the frame count.
fn write_frames(
    target: &Path,
    port: &str,
    parts: &[(u32, Vec<TimedFrame>)],
    code: PixelCode,
) -> Result<usize, ImportError> {
    let mut w = DumpWriter::create_at(
        target,
        DumpOptions {
            kind: DumpType::ImageJpg,
            tx_time: true,
            rx_time: false,
            overwrite: true,
        },
    )?;
    let t0 = parts[0].1[0].time;
    let t1 = parts
        .last()
        .and_then(|(_, frames)| frames.last())
        .map_or(t0, |p| p.time);
    w.connection(t0, port, true)?;
    let mut count = 0usize;
    for (_, frames) in parts {
        for f in frames {
            let seq = i32::try_from(count).unwrap_or(i32::MAX);
            w.copy_image_file(Some(Stamp::new(seq, f.time)), f.time, &f.file, code)?;
            count += 1;
        }
    }
    w.connection(t1, port, false)?;
    w.finish()?;
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_txt_columns() {
        let p = Path::new("data.txt");
        let s = parse_data_txt("1600000000.5 00000583\n\n1600000000.545,584\n", p).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!((s[1].line, s[1].time), (3, 1600000000.545));
        let e = parse_data_txt("1.0 1\nabc 2\n", p).unwrap_err().to_string();
        assert_eq!(e, "data.txt line 2: column 1 \"abc\" is not a time");
        let e = parse_data_txt("2.0\n1.0\n", p).unwrap_err().to_string();
        assert!(
            e.contains("line 2: column 1 1 goes back from 2 (line 1)"),
            "{e}"
        );
    }

    #[test]
    fn participant_logs_in_each_form() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        fs::write(d.join("data.log"), "10.0 7\n10.1 8\n").unwrap();
        let t = parse_participant_log(d).unwrap();
        assert_eq!(t[&8], (10.1, 2));
        fs::write(d.join("data.log"), "10.0\n10.1\n").unwrap();
        assert_eq!(parse_participant_log(d).unwrap()[&1], (10.1, 2));
        fs::write(
            d.join("data.log"),
            "0 10.0 00000583.jpg [rgb]\n1 10.2 00000584.jpg\n",
        )
        .unwrap();
        assert_eq!(parse_participant_log(d).unwrap()[&584], (10.2, 2));
        fs::write(
            d.join("data.log"),
            "0 10.0 00000583.jpg [rgb]\n1 x 00000584.jpg\n",
        )
        .unwrap();
        let e = parse_participant_log(d).unwrap_err().to_string();
        assert!(
            e.contains("data.log line 2: field 2 \"x\" is not a time"),
            "{e}"
        );
        fs::write(d.join("data.log"), "10.0 7\n10.1 7\n").unwrap();
        let e = parse_participant_log(d).unwrap_err().to_string();
        assert!(e.contains("line 2: frame 7 is also on line 1"), "{e}");
        fs::write(d.join("info.log"), "Type: Image:jpg;\nStamp: tx;\n").unwrap();
        fs::write(d.join("data.log"), "4 20.5 00000003.jpg [rgb]\n").unwrap();
        assert_eq!(parse_participant_log(d).unwrap()[&3], (20.5, 1));
    }
}
