//! A run spread over several processes: a timely cluster (`-n` processes, this one `-p`, their
//! addresses in `--hostfile`), each process with `-w` worker threads.
//!
//! Every process builds the same graph and reads its shard of every task's episodes; the
//! learner (training, evaluation, the knowledge space's memoVB laps) lives on worker 0, in
//! process 0, which alone writes the report folder. The other processes ("peers") encode their
//! episodes and summarise their slices of the memoVB batches; the differential `memo_stats`
//! collection sums the statistics from all of them.
//!
//! Stop a cluster at process 0: SIGINT / SIGTERM there ends the stream after the last complete
//! checkpoint, and every process with it. A peer that dies takes the cluster down (timely's
//! links between processes are TCP connections), and process 0 exits with an error; its last
//! checkpoint stands, and the same commands with `--resume` on process 0 go on from it.

use std::path::{Path, PathBuf};

/// The cluster flags of `stellar run` and `stellar serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ClusterArgs {
    /// Processes in the timely cluster (1: this process alone).
    #[arg(short = 'n', long, default_value_t = 1)]
    pub processes: usize,
    /// This process's index in the cluster (0 writes the report folder and trains).
    #[arg(short = 'p', long, default_value_t = 0)]
    pub process: usize,
    /// A text file with one `host:port` per line, process 0 first (default: 127.0.0.1 at
    /// ports 2101, 2102, ...).
    #[arg(long)]
    pub hostfile: Option<PathBuf>,
}

impl Default for ClusterArgs {
    fn default() -> Self {
        Self {
            processes: 1,
            process: 0,
            hostfile: None,
        }
    }
}

/// A validated cluster layout.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cluster {
    /// This process's index.
    pub process: usize,
    /// Every process's address (empty for a single process).
    pub addresses: Vec<String>,
}

impl Default for Cluster {
    fn default() -> Self {
        Self::single()
    }
}

impl Cluster {
    /// One process, no network.
    pub fn single() -> Self {
        Self {
            process: 0,
            addresses: Vec::new(),
        }
    }

    /// The layout the flags describe; an error names the flag or the hostfile line at fault.
    pub fn from_args(args: &ClusterArgs) -> anyhow::Result<Self> {
        if args.processes == 0 {
            anyhow::bail!("--processes must be at least 1");
        }
        if args.process >= args.processes {
            anyhow::bail!(
                "--process {} is not in a cluster of {} process(es) (indices 0..{})",
                args.process,
                args.processes,
                args.processes - 1
            );
        }
        if args.processes == 1 {
            if args.hostfile.is_some() {
                anyhow::bail!("--hostfile needs --processes 2 or more");
            }
            return Ok(Self::single());
        }
        let addresses = match &args.hostfile {
            Some(path) => read_hostfile(path, args.processes)?,
            None => (0..args.processes)
                .map(|i| format!("127.0.0.1:{}", 2101 + i))
                .collect(),
        };
        Ok(Self {
            process: args.process,
            addresses,
        })
    }

    /// Processes in the cluster.
    pub fn processes(&self) -> usize {
        self.addresses.len().max(1)
    }

    /// Whether this process leads (trains, evaluates, writes the report folder).
    pub fn leads(&self) -> bool {
        self.process == 0
    }

    /// The timely configuration for `threads` worker threads in this process.
    pub fn timely(&self, threads: usize) -> timely::Config {
        let threads = threads.max(1);
        if self.addresses.is_empty() {
            return if threads == 1 {
                timely::Config::thread()
            } else {
                timely::Config::process(threads)
            };
        }
        timely::Config {
            communication: timely::CommunicationConfig::Cluster {
                threads,
                process: self.process,
                addresses: self.addresses.clone(),
                report: false,
                zerocopy: false,
            },
            worker: timely::WorkerConfig::default(),
        }
    }

    /// The process a global worker index belongs to, with `threads` workers per process.
    pub fn process_of(worker: usize, threads: usize) -> usize {
        worker / threads.max(1)
    }
}

/// The first `processes` addresses of a hostfile (blank lines and `#` comments skipped).
fn read_hostfile(path: &Path, processes: usize) -> anyhow::Result<Vec<String>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("reading the hostfile {}: {e}", path.display()))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if line
            .rsplit_once(':')
            .is_none_or(|(_, p)| p.parse::<u16>().is_err())
        {
            anyhow::bail!(
                "{} line {}: `{line}` is not host:port",
                path.display(),
                n + 1
            );
        }
        out.push(line.to_string());
        if out.len() == processes {
            return Ok(out);
        }
    }
    anyhow::bail!(
        "{}: {} address(es) for --processes {processes}",
        path.display(),
        out.len()
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn flags_that_cannot_form_a_cluster_are_refused_by_name() {
        let bad = |processes, process, hostfile: Option<&str>| {
            Cluster::from_args(&ClusterArgs {
                processes,
                process,
                hostfile: hostfile.map(PathBuf::from),
            })
            .unwrap_err()
            .to_string()
        };
        assert!(bad(0, 0, None).contains("--processes"));
        assert!(bad(2, 2, None).contains("--process 2"));
        assert!(bad(1, 0, Some("hosts")).contains("--hostfile"));
        let dir = std::env::temp_dir().join(format!("stellar-hostfile-{}", std::process::id()));
        std::fs::write(&dir, "# two peers\n127.0.0.1:4000\n\nlocalhost\n").unwrap();
        let msg = bad(2, 0, dir.to_str());
        assert!(msg.contains("line 4") && msg.contains("host:port"), "{msg}");
        std::fs::write(&dir, "127.0.0.1:4000\n").unwrap();
        assert!(bad(2, 1, dir.to_str()).contains("1 address(es)"));
        std::fs::write(&dir, "127.0.0.1:4000\n127.0.0.1:4001\n127.0.0.1:4002\n").unwrap();
        let ok = Cluster::from_args(&ClusterArgs {
            processes: 2,
            process: 1,
            hostfile: Some(dir.clone()),
        })
        .unwrap();
        assert_eq!(ok.addresses, vec!["127.0.0.1:4000", "127.0.0.1:4001"]);
        assert!(!ok.leads());
        let _ = std::fs::remove_file(dir);
    }
}
