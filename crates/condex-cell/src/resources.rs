//! What each node of a running cell holds, sampled by the launcher: its resident memory and
//! open file descriptors (from `/proc`), and the iceoryx2 entries of the machine (`/dev/shm`
//! and `/tmp/iceoryx2`). `resources.csv` in the run's folder has every sample; the summary
//! has each node's slopes, so a long run shows whether anything grows.

use crate::process::NodeChild;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

/// One node's figures over the run (over its longest-lived process: a restart starts anew).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct NodeResources {
    pub samples: usize,
    pub rss_kib_first: u64,
    pub rss_kib_last: u64,
    pub rss_kib_max: u64,
    /// The least-squares slope over the samples after the first minute, KiB per hour.
    pub rss_kib_per_hour: f64,
    pub fds_first: u64,
    pub fds_last: u64,
    pub fds_per_hour: f64,
}

/// One sample of a process: (t_s, rss_kib, fds).
pub type Sample = (f64, u64, u64);

/// The samples of a run.
#[derive(Default)]
pub struct Sampler {
    /// (node, pid) -> its samples
    series: BTreeMap<(&'static str, u32), Vec<Sample>>,
    /// (t_s, iceoryx2 entries)
    pub ipc_entries: Vec<(f64, u64)>,
    csv: Option<std::fs::File>,
}

/// Resident memory (KiB) and open descriptors of process `pid`; `None` once it is gone.
fn of_process(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status.lines().find_map(|l| l.strip_prefix("VmRSS:"))?.trim().trim_end_matches("kB").trim().parse().ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some((rss, fds))
}

/// The iceoryx2 entries of this machine: shared memory and the files of its nodes and services.
pub fn ipc_entries() -> u64 {
    let shm =
        std::fs::read_dir("/dev/shm").map_or(0, |d| d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("iox2")).count());
    fn files(dir: &Path) -> usize {
        std::fs::read_dir(dir).map_or(0, |d| d.flatten().map(|e| if e.path().is_dir() { files(&e.path()) } else { 1 }).sum())
    }
    (shm + files(Path::new("/tmp/iceoryx2"))) as u64
}

impl Sampler {
    /// A sampler writing every sample to `csv` (a failure to create it is logged, not fatal).
    pub fn new(csv: &Path) -> Self {
        let csv = match std::fs::File::create(csv) {
            Ok(mut f) => {
                let _ = writeln!(f, "t_s,node,pid,rss_kib,fds,ipc_entries");
                Some(f)
            }
            Err(e) => {
                tracing::warn!("cannot write {}: {e}; the node resources are not sampled to a file", csv.display());
                None
            }
        };
        Self { csv, ..Self::default() }
    }

    /// One sample of every running node at `t_s`.
    pub fn sample(&mut self, t_s: f64, children: &[NodeChild]) {
        let ipc = ipc_entries();
        self.ipc_entries.push((t_s, ipc));
        for c in children {
            let pid = c.child.id();
            let Some((rss, fds)) = of_process(pid) else { continue };
            self.series.entry((c.name.as_str(), pid)).or_default().push((t_s, rss, fds));
            if let Some(f) = &mut self.csv {
                let _ = writeln!(f, "{t_s:.1},{},{pid},{rss},{fds},{ipc}", c.name.as_str());
            }
        }
    }

    /// Every process's samples: (node, its samples in time order), for a plot.
    pub fn series(&self) -> Vec<(String, Vec<Sample>)> {
        self.series.iter().map(|((node, _), s)| (node.to_string(), s.clone())).collect()
    }

    /// Each node's figures, over its longest-lived process.
    pub fn per_node(&self) -> BTreeMap<&'static str, NodeResources> {
        let mut out: BTreeMap<&'static str, &Vec<Sample>> = BTreeMap::new();
        for ((node, _), s) in &self.series {
            let span = |s: &Vec<Sample>| s.last().map_or(0.0, |l| l.0) - s.first().map_or(0.0, |f| f.0);
            if out.get(node).is_none_or(|best| span(s) > span(best)) {
                out.insert(node, s);
            }
        }
        out.into_iter()
            .map(|(node, s)| {
                let t0 = s[0].0;
                let settled: Vec<&Sample> = s.iter().filter(|x| x.0 - t0 >= 60.0).collect();
                let slope = |y: fn(&Sample) -> f64| slope_per_hour(&settled.iter().map(|x| (x.0, y(x))).collect::<Vec<_>>());
                let last = s[s.len() - 1];
                (
                    node,
                    NodeResources {
                        samples: s.len(),
                        rss_kib_first: s[0].1,
                        rss_kib_last: last.1,
                        rss_kib_max: s.iter().map(|x| x.1).max().unwrap_or(0),
                        rss_kib_per_hour: slope(|x| x.1 as f64),
                        fds_first: s[0].2,
                        fds_last: last.2,
                        fds_per_hour: slope(|x| x.2 as f64),
                    },
                )
            })
            .collect()
    }
}

/// The least-squares slope of `(t_s, y)` per hour; 0 for fewer than two distinct times.
pub fn slope_per_hour(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    if points.len() < 2 {
        return 0.0;
    }
    let mean_t = points.iter().map(|p| p.0).sum::<f64>() / n;
    let mean_y = points.iter().map(|p| p.1).sum::<f64>() / n;
    let stt: f64 = points.iter().map(|p| (p.0 - mean_t).powi(2)).sum();
    if stt <= 0.0 {
        return 0.0;
    }
    let sty: f64 = points.iter().map(|p| (p.0 - mean_t) * (p.1 - mean_y)).sum();
    sty / stt * 3600.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_is_per_hour_and_flat_or_short_series_have_none() {
        let line: Vec<(f64, f64)> = (0..10).map(|i| (i as f64 * 60.0, 1000.0 + 2.0 * i as f64)).collect();
        assert!((slope_per_hour(&line) - 120.0).abs() < 1e-9, "2 KiB a minute");
        assert_eq!(slope_per_hour(&[(0.0, 5.0), (0.0, 9.0)]), 0.0);
        assert_eq!(slope_per_hour(&[(3.0, 5.0)]), 0.0);
    }

    #[test]
    fn this_process_reads_its_memory_and_descriptors() {
        let (rss, fds) = of_process(std::process::id()).unwrap();
        assert!(rss > 100 && fds >= 3, "{rss} KiB, {fds} descriptors");
        assert!(of_process(u32::MAX).is_none());
    }
}
