//! Which CPUs the camera path runs on, and which the rest of the service.
//!
//! The camera path spends milliseconds of CPU on each image (Farneback flow: its cost is in
//! `docs/design.md` "Method"); the MoCap path a few hundred
//! microseconds per answer. Sharing CPUs, a MoCap answer woken while the camera thread runs waits
//! out the scheduler's slice (~3 ms under EEVDF): measured on 2 vCPUs, `cargo bench --bench serve`,
//! MoCap p99 3.6–5.5 ms unpinned against 1.1–2.8 ms with the camera on a CPU of its own (flow p99
//! unchanged or lower). So by default (`--camera-cpus auto`) the camera thread (and the
//! OpenCV workers it starts, which inherit its mask) gets the upper half of the CPUs this process
//! may use and every other thread of the service the lower half; with one CPU nothing is pinned.
//! Other processes are not affected: this only restricts our own threads.
//!
//! [`plan`] is the decision, a pure function; [`available`] and [`pin_current_thread`] are the
//! system calls.

use std::fmt;
use std::str::FromStr;

/// How `--camera-cpus` chose.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraCpus {
    /// The upper half of the available CPUs for the camera path, when there are two or more.
    Auto,
    /// No pinning: every thread may run on every available CPU.
    Off,
    /// These CPUs for the camera path, the other available ones for the rest.
    List(Vec<usize>),
}

/// CPUs for the camera path and for everything else; disjoint, neither empty.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuPlan {
    /// The camera thread's CPUs.
    pub camera: Vec<usize>,
    /// Every other thread's CPUs (port tasks, the MoCap path, answers).
    pub rest: Vec<usize>,
}

/// Why a CPU choice cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CpuError {
    /// The text is not `auto`, `off` or a CPU list.
    #[error("{0:?}: expected auto, off or a CPU list such as 1 or 2-3,6")]
    Syntax(String),
    /// A CPU asked for that this process may not use.
    #[error("CPU {cpu} is not one this process may use (available: {})", list_text(.available))]
    Unavailable {
        /// The CPU asked for.
        cpu: usize,
        /// The CPUs there are.
        available: Vec<usize>,
    },
    /// The list leaves no CPU for the rest of the service.
    #[error("the camera path would have every available CPU ({}); leave at least one for the rest, or say off", list_text(.0))]
    NothingLeft(Vec<usize>),
    /// The system would not say which CPUs this thread may use.
    #[error("reading this thread's CPU affinity: {0}")]
    Query(String),
    /// The system refused the affinity.
    #[error("setting the CPU affinity to {}: {why}", list_text(.cpus))]
    System {
        /// The CPUs asked for.
        cpus: Vec<usize>,
        /// The system's answer.
        why: String,
    },
}

/// A CPU list as the kernel writes one (`0-3,6`).
pub fn list_text(cpus: &[usize]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        if !out.is_empty() {
            out.push(',');
        }
        if j > i {
            out.push_str(&format!("{}-{}", cpus[i], cpus[j]));
        } else {
            out.push_str(&cpus[i].to_string());
        }
        i = j + 1;
    }
    out
}

/// Most CPUs a list may name: the kernel's `CPU_SETSIZE`.
const MAX_CPU: usize = 1023;

impl FromStr for CameraCpus {
    type Err = CpuError;

    fn from_str(s: &str) -> Result<Self, CpuError> {
        let bad = || CpuError::Syntax(s.to_string());
        match s.trim() {
            "auto" => return Ok(CameraCpus::Auto),
            "off" | "none" => return Ok(CameraCpus::Off),
            _ => {}
        }
        let mut cpus = Vec::new();
        for part in s.trim().split(',') {
            let num = |t: &str| {
                t.trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|&c| c <= MAX_CPU)
                    .ok_or_else(bad)
            };
            match part.split_once('-') {
                Some((a, b)) => {
                    let (a, b) = (num(a)?, num(b)?);
                    if a > b {
                        return Err(bad());
                    }
                    cpus.extend(a..=b);
                }
                None => cpus.push(num(part)?),
            }
        }
        cpus.sort_unstable();
        cpus.dedup();
        Ok(CameraCpus::List(cpus))
    }
}

impl fmt::Display for CameraCpus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CameraCpus::Auto => f.write_str("auto"),
            CameraCpus::Off => f.write_str("off"),
            CameraCpus::List(c) => f.write_str(&list_text(c)),
        }
    }
}

/// What `choice` means for a camera path computing `flow`: `auto` pins only Farneback's flow,
/// whose cost an image (`docs/design.md` "Method") would hold the MoCap answers up; DIS's tenth
/// of it does not, and pinning it adds a hop between CPUs to every flow answer (`cargo bench
/// --bench serve`, 2026-12-24: flow p99 1.91 ms unpinned, 2.64 ms pinned). `off` and a list mean what they say for either flow.
pub fn for_flow(choice: &CameraCpus, flow: crate::flow::FlowMethod) -> CameraCpus {
    match (choice, flow) {
        (CameraCpus::Auto, crate::flow::FlowMethod::Dis) => CameraCpus::Off,
        (c, _) => c.clone(),
    }
}

/// The plan for `choice` given the CPUs this process may use (sorted); `None`: pin nothing.
pub fn plan(choice: &CameraCpus, available: &[usize]) -> Result<Option<CpuPlan>, CpuError> {
    match choice {
        CameraCpus::Off => Ok(None),
        CameraCpus::Auto if available.len() < 2 => Ok(None),
        CameraCpus::Auto => {
            let half = available.len() / 2;
            Ok(Some(CpuPlan {
                camera: available[half..].to_vec(),
                rest: available[..half].to_vec(),
            }))
        }
        CameraCpus::List(cpus) => {
            if let Some(&cpu) = cpus.iter().find(|c| !available.contains(c)) {
                return Err(CpuError::Unavailable {
                    cpu,
                    available: available.to_vec(),
                });
            }
            let rest: Vec<usize> = available
                .iter()
                .copied()
                .filter(|c| !cpus.contains(c))
                .collect();
            if rest.is_empty() {
                return Err(CpuError::NothingLeft(cpus.clone()));
            }
            Ok(Some(CpuPlan {
                camera: cpus.clone(),
                rest,
            }))
        }
    }
}

/// The CPUs the calling thread may run on, sorted.
pub fn available() -> Result<Vec<usize>, CpuError> {
    use nix::sched::{sched_getaffinity, CpuSet};
    use nix::unistd::Pid;
    let set = sched_getaffinity(Pid::from_raw(0)).map_err(|e| CpuError::Query(e.to_string()))?;
    Ok((0..CpuSet::count())
        .filter(|&c| set.is_set(c).unwrap_or(false))
        .collect())
}

/// Restricts the calling thread (and the threads it starts afterwards) to `cpus`.
pub fn pin_current_thread(cpus: &[usize]) -> Result<(), CpuError> {
    pin_thread(0, cpus)
}

/// Restricts the thread `tid` of this process (0: the calling one) to `cpus`.
pub fn pin_thread(tid: i32, cpus: &[usize]) -> Result<(), CpuError> {
    use nix::sched::{sched_setaffinity, CpuSet};
    use nix::unistd::Pid;
    let fail = |why: String| CpuError::System {
        cpus: cpus.to_vec(),
        why,
    };
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c).map_err(|e| fail(e.to_string()))?;
    }
    sched_setaffinity(Pid::from_raw(tid), &set).map_err(|e| fail(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_parse_like_the_kernels_and_print_back() {
        assert_eq!("auto".parse(), Ok(CameraCpus::Auto));
        assert_eq!("off".parse(), Ok(CameraCpus::Off));
        let l: CameraCpus = "6,2-3, 3".parse().unwrap();
        assert_eq!(l, CameraCpus::List(vec![2, 3, 6]));
        assert_eq!(l.to_string(), "2-3,6");
        assert_eq!(list_text(&[0, 1, 2, 4, 6, 7]), "0-2,4,6-7");
        for bad in ["", "x", "3-1", "1,,2", "-1", "99999", "1-"] {
            assert!(
                matches!(bad.parse::<CameraCpus>(), Err(CpuError::Syntax(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn auto_gives_the_camera_the_upper_half_and_needs_two_cpus() {
        assert_eq!(plan(&CameraCpus::Auto, &[0]), Ok(None));
        assert_eq!(
            plan(&CameraCpus::Auto, &[0, 1]),
            Ok(Some(CpuPlan {
                camera: vec![1],
                rest: vec![0]
            }))
        );
        let p = plan(&CameraCpus::Auto, &[0, 1, 2, 3, 4]).unwrap().unwrap();
        assert_eq!((p.camera, p.rest), (vec![2, 3, 4], vec![0, 1]));
        assert_eq!(plan(&CameraCpus::Off, &[0, 1]), Ok(None));
    }

    #[test]
    fn a_list_must_be_available_and_leave_a_cpu() {
        let avail = [0, 1, 4, 5];
        let p = plan(&CameraCpus::List(vec![4]), &avail).unwrap().unwrap();
        assert_eq!((p.camera, p.rest), (vec![4], vec![0, 1, 5]));
        assert_eq!(
            plan(&CameraCpus::List(vec![2]), &avail),
            Err(CpuError::Unavailable {
                cpu: 2,
                available: avail.to_vec()
            })
        );
        assert!(matches!(
            plan(&CameraCpus::List(avail.to_vec()), &avail),
            Err(CpuError::NothingLeft(_))
        ));
    }

    #[test]
    fn a_thread_pinned_runs_where_it_was_put() {
        // On a thread of its own: the test harness's threads stay as they were.
        std::thread::spawn(|| {
            let cpus = available().unwrap();
            assert!(!cpus.is_empty());
            let one = [*cpus.last().unwrap()];
            pin_current_thread(&one).unwrap();
            assert_eq!(available().unwrap(), one);
            let inherited = std::thread::spawn(|| available().unwrap()).join().unwrap();
            assert_eq!(
                inherited, one,
                "threads started afterwards inherit the mask"
            );
            assert!(matches!(
                pin_current_thread(&[MAX_CPU + 5]),
                Err(CpuError::System { .. })
            ));
        })
        .join()
        .unwrap();
    }
}
