//! Load and faults for `stellar serve` (the fleet issue's benchmark, loopback only).
//!
//! ROBOTS robots upload EPISODES recorded episodes each (ROS 2 JointState MCAP, 7 joints,
//! FRAMES frames), concurrently, through `stellar::fleet::Uploader`, to a real
//! `stellar serve --ingest-only` process. KILLS times, evenly through the run (once a quarter,
//! a half, three quarters of the uploads are acknowledged, for 3), the server gets SIGKILL
//! with uploads in flight and is started again on the same address while the robots retry.
//!
//! Then the dataset the service wrote is read with Stellar's reader and checked against what
//! the clients sent, **by content**: the SHA-256 of each episode's instruction and every
//! frame's state and action values (as float32, what the dataset stores), computed on the
//! client from the frames it recorded and on the dataset from the frames read back. Every
//! acknowledged upload must be there exactly once and nothing else (the ledger is not
//! consulted for that; its agreement is reported beside). Printed: throughput over the whole
//! run and outside the outages (an outage: from the kill to the first acknowledgement after
//! the restart), latency quantiles, the data and episode-metadata files the dataset ended
//! with (appends are batched into files of at most `--data-file-mb`, 100 MiB), and the figures
//! docs/RESULTS.md quotes.
//!
//! The robots' rate limit is lifted (`--robot-uploads-per-minute`, `--robot-upload-burst`) so
//! that the figures are the service's, not the allowance of 2 uploads a second per robot.
//!
//! ```sh
//! cargo build -p stellar --bin stellar --example bench_ingest
//! $CARGO_TARGET_DIR/debug/examples/bench_ingest [ROBOTS=16] [EPISODES=625] [FRAMES=100] [KILLS=3]
//! ```

use std::collections::{BTreeMap, HashMap};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use stellar::fleet::{Uploader, record_episode};
use stellar_data::Frame;
use stellar_ingest::content_id;
use stellar_lerobot::LeRobotDataset;

const JOINTS: usize = 7;
const TASKS: [&str; 4] = [
    "Reach the goal.",
    "Open the drawer.",
    "Press the button.",
    "Close the window.",
];

fn arg(i: usize, default: usize) -> anyhow::Result<usize> {
    std::env::args().nth(i).map_or(Ok(default), |a| {
        a.parse().with_context(|| format!("argument {i}: `{a}`"))
    })
}

/// The `stellar` binary built beside this example.
fn stellar_bin() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("stellar"))
        .context("locating the stellar binary")?;
    if !bin.is_file() {
        bail!(
            "{}: not built (cargo build -p stellar --bin stellar)",
            bin.display()
        );
    }
    Ok(bin)
}

/// A smooth joint trajectory, different for every (robot, episode) (checked: the run refuses
/// to start if two uploads are the same).
fn frames(robot: usize, episode: usize, n: usize) -> Vec<Frame> {
    let phase = robot as f32 * 0.37 + episode as f32 * 1e-4;
    (0..n)
        .map(|k| {
            let t = k as f32 / 80.0;
            let state: Vec<f32> = (0..JOINTS)
                .map(|j| (t * (1.0 + j as f32 * 0.3) + phase).sin())
                .collect();
            let action = state.iter().map(|s| s * 0.9 + 0.01).collect();
            Frame {
                frame_index: k,
                timestamp: t,
                state,
                action,
                images: BTreeMap::new(),
            }
        })
        .collect()
}

/// The content an episode carries: its instruction and every frame's state and action, as
/// the float32 values the dataset stores, hashed (SHA-256, hex).
fn content_hash<'a>(instruction: &str, frames: impl Iterator<Item = &'a Frame>) -> String {
    let mut bytes = instruction.as_bytes().to_vec();
    bytes.push(0);
    for f in frames {
        for v in f.state.iter().chain(&f.action) {
            bytes.extend(v.to_le_bytes());
        }
        bytes.push(0);
    }
    content_id(&bytes)
}

fn serve(bin: &Path, dir: &Path, port: u16) -> anyhow::Result<Child> {
    let mut child = Command::new(bin)
        .args(["serve", "--ingest-only"])
        .arg("--dataset")
        .arg(dir.join("dataset"))
        .arg("--tokens")
        .arg(dir.join("tokens.toml"))
        .args(["--bind", &format!("127.0.0.1:{port}"), "--fps", "80"])
        .args(["--robot-uploads-per-minute", "10000000"])
        .args(["--robot-upload-burst", "10000000"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let mut first = String::new();
    BufReader::new(child.stdout.take().context("stdout")?).read_line(&mut first)?;
    if !first.contains("listening on") {
        bail!("stellar serve did not start: {first}");
    }
    Ok(child)
}

fn pending(port: u16) -> Option<u64> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let mut resp = agent
        .get(format!("http://127.0.0.1:{port}/v1/status"))
        .header("Authorization", "Bearer token-0")
        .call()
        .ok()?;
    let v: serde_json::Value =
        serde_json::from_str(&resp.body_mut().read_to_string().ok()?).ok()?;
    v["pending"].as_u64()
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Files under `dir` (recursively).
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

/// One acknowledged upload.
struct Receipt {
    /// Index of the upload in `sent`.
    upload: usize,
    id: String,
    /// Seconds from the start when the acknowledgement came.
    at: f64,
    latency: f64,
    attempts: usize,
}

fn lock<T>(m: &Mutex<T>) -> anyhow::Result<std::sync::MutexGuard<'_, T>> {
    m.lock().map_err(|_| anyhow::anyhow!("poisoned"))
}

fn main() -> anyhow::Result<()> {
    let robots = arg(1, 16)?;
    let episodes = arg(2, 625)?;
    let n_frames = arg(3, 100)?;
    let kills = arg(4, 3)?;
    let bin = stellar_bin()?;
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path();
    let mut tokens = String::from("[robots]\n");
    for r in 0..robots {
        tokens.push_str(&format!(
            "robot-{r} = \"sha256:{}\"\n",
            content_id(format!("token-{r}").as_bytes())
        ));
    }
    std::fs::write(dir.join("tokens.toml"), tokens)?;

    // Every episode recorded beforehand, so the clients only upload; what each sent is kept
    // as (robot, upload id, content hash).
    let names: Vec<String> = (0..JOINTS).map(|j| format!("joint_{j}")).collect();
    let rec = dir.join("recorded");
    std::fs::create_dir_all(&rec)?;
    let mut uploads: Vec<Vec<(usize, Vec<u8>)>> = vec![Vec::new(); robots];
    let mut sent: Vec<(usize, String, String)> = Vec::new();
    let mut bytes_total = 0usize;
    let recording = Instant::now();
    for e in 0..episodes {
        for (r, mine) in uploads.iter_mut().enumerate() {
            let path = rec.join("episode.mcap");
            let task = TASKS[(r + e) % TASKS.len()];
            let fr = frames(r, e, n_frames);
            let bytes = record_episode(&path, task, &fr, (&names, &names), 12_500_000)?;
            bytes_total += bytes.len();
            mine.push((sent.len(), bytes.clone()));
            sent.push((r, content_id(&bytes), content_hash(task, fr.iter())));
        }
    }
    let total = sent.len();
    let distinct: std::collections::HashSet<&str> =
        sent.iter().map(|(_, _, h)| h.as_str()).collect();
    if distinct.len() != total {
        bail!(
            "{} of {total} recordings have the same content: the check by content needs them apart",
            total - distinct.len()
        );
    }
    println!(
        "bench_ingest: {robots} robots x {episodes} episodes = {total} uploads ({n_frames} frames, \
         {:.1} KiB each on average; recorded in {:.1} s), {kills} SIGKILLs",
        bytes_total as f64 / total as f64 / 1024.0,
        recording.elapsed().as_secs_f64()
    );

    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let server = Arc::new(Mutex::new(serve(&bin, dir, port)?));
    let acked = Arc::new(AtomicUsize::new(0));
    let receipts = Arc::new(Mutex::new(Vec::<Receipt>::new()));
    let started = Instant::now();
    let clients: Vec<_> = uploads
        .into_iter()
        .enumerate()
        .map(|(r, mine)| {
            let (acked, receipts) = (Arc::clone(&acked), Arc::clone(&receipts));
            let base = format!("http://127.0.0.1:{port}");
            std::thread::spawn(move || -> anyhow::Result<()> {
                let mut up = Uploader::new(&base, &format!("token-{r}"), None)?;
                up.retry_for = Duration::from_secs(120);
                for (upload, bytes) in mine {
                    let t0 = Instant::now();
                    let got = up.upload(&bytes)?;
                    lock(&receipts)?.push(Receipt {
                        upload,
                        id: got.id,
                        at: started.elapsed().as_secs_f64(),
                        latency: t0.elapsed().as_secs_f64(),
                        attempts: got.attempts,
                    });
                    acked.fetch_add(1, Ordering::SeqCst);
                }
                Ok(())
            })
        })
        .collect();

    // The faults: SIGKILL at evenly spaced points of the run, each followed by a restart on
    // the same address; (kill time, acknowledged then, restart time).
    let mut outages: Vec<(f64, usize, f64)> = Vec::new();
    for k in 1..=kills {
        let at = total * k / (kills + 1);
        while acked.load(Ordering::SeqCst) < at {
            std::thread::sleep(Duration::from_millis(2));
        }
        let acked_then = acked.load(Ordering::SeqCst);
        let killed = started.elapsed().as_secs_f64();
        {
            let mut s = lock(&server)?;
            s.kill()?;
            s.wait()?;
        }
        std::thread::sleep(Duration::from_millis(300));
        *lock(&server)? = serve(&bin, dir, port)?;
        outages.push((killed, acked_then, started.elapsed().as_secs_f64()));
    }
    for c in clients {
        c.join()
            .map_err(|_| anyhow::anyhow!("an uploader panicked"))??;
    }
    let wall = started.elapsed().as_secs_f64();

    // Wait until everything spooled is appended, then stop the service (SIGTERM: a clean stop)
    // and read the dataset it wrote.
    let wait = Instant::now();
    while pending(port) != Some(0) {
        if wait.elapsed() > Duration::from_secs(300) {
            bail!("the service did not append its spool in 300 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let appended = wait.elapsed().as_secs_f64();
    {
        let mut s = lock(&server)?;
        Command::new("kill")
            .args(["-TERM", &s.id().to_string()])
            .status()?;
        s.wait()?;
    }
    let root = dir.join("dataset");
    let ds = LeRobotDataset::open(&root)?;
    let reading = Instant::now();
    let mut in_dataset: HashMap<String, usize> = HashMap::new();
    for p in 0..ds.episodes().len() {
        let ep = ds.read_episode(p)?;
        *in_dataset
            .entry(content_hash(&ep.task.instruction, ep.frames.iter()))
            .or_default() += 1;
    }
    let read_s = reading.elapsed().as_secs_f64();
    let receipts = lock(&receipts)?;
    let mut lost = 0;
    let mut duplicated = 0;
    let mut wrong_id = 0;
    for r in receipts.iter() {
        let (_, id, hash) = &sent[r.upload];
        if *id != r.id {
            wrong_id += 1;
        }
        match in_dataset.get(hash) {
            None => lost += 1,
            Some(&n) if n > 1 => duplicated += 1,
            Some(_) => {}
        }
    }
    let foreign = in_dataset
        .keys()
        .filter(|h| !distinct.contains(h.as_str()))
        .count();
    let ledger = stellar_ingest::Ledger::load(&root)?;
    let ledger_agrees = ledger.episodes.len() == ds.episodes().len()
        && ledger.episodes.iter().zip(ds.episodes()).all(|(l, m)| {
            m.metadata.get("source").and_then(|v| v.as_str())
                == Some(format!("stellar-ingest upload {}", l.id).as_str())
        });

    // Throughput outside the outages: acknowledgements outside [kill, first ack after restart].
    let mut ats: Vec<f64> = receipts.iter().map(|r| r.at).collect();
    ats.sort_by(f64::total_cmp);
    let mut windows = Vec::new();
    for &(killed, _, restarted) in &outages {
        let back = ats.iter().copied().find(|&t| t > restarted).unwrap_or(wall);
        windows.push((killed, back));
    }
    let down: f64 = windows.iter().map(|(a, b)| b - a).sum();
    let inside = ats
        .iter()
        .filter(|&&t| windows.iter().any(|&(a, b)| t > a && t < b))
        .count();
    let retried = receipts.iter().filter(|r| r.attempts > 1).count();
    let mut all: Vec<f64> = receipts.iter().map(|r| r.latency * 1e3).collect();
    let mut first: Vec<f64> = receipts
        .iter()
        .filter(|r| r.attempts == 1)
        .map(|r| r.latency * 1e3)
        .collect();
    all.sort_by(f64::total_cmp);
    first.sort_by(f64::total_cmp);
    let files = files_under(&root);
    let data_files = files
        .iter()
        .filter(|p| p.starts_with(root.join("data")))
        .count();
    let episode_files = files
        .iter()
        .filter(|p| p.starts_with(root.join("meta/episodes")))
        .count();
    let data_bytes: u64 = files
        .iter()
        .filter(|p| p.starts_with(root.join("data")))
        .filter_map(|p| p.metadata().ok())
        .map(|m| m.len())
        .sum();

    for (i, ((killed, acked_then, restarted), (_, back))) in
        outages.iter().zip(&windows).enumerate()
    {
        println!(
            "kill {}: SIGKILL at {killed:.2} s with {acked_then} of {total} acknowledged; listening \
             again after {:.2} s, first acknowledgement after {:.2} s",
            i + 1,
            restarted - killed,
            back - killed
        );
    }
    println!(
        "uploads: {} acknowledged in {wall:.2} s = {:.1} uploads/s ({:.1} MiB/s); outside the \
         outages ({:.2} s down in all): {:.1} uploads/s; {retried} needed a retry",
        receipts.len(),
        receipts.len() as f64 / wall,
        bytes_total as f64 / wall / (1 << 20) as f64,
        down,
        (receipts.len() - inside) as f64 / (wall - down)
    );
    println!(
        "latency, answered at the first attempt ({} uploads): p50 {:.1} ms, p99 {:.1} ms",
        first.len(),
        quantile(&first, 0.5),
        quantile(&first, 0.99)
    );
    println!(
        "latency, every upload with its retries ({}): p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        all.len(),
        quantile(&all, 0.5),
        quantile(&all, 0.99),
        all.last().copied().unwrap_or(f64::NAN)
    );
    println!(
        "dataset: {} episodes, appended {appended:.2} s after the last acknowledgement, read \
         back in {read_s:.1} s; {data_files} data files ({:.1} MiB), {episode_files} \
         episode-metadata files; ledger agrees with the episodes: {ledger_agrees}",
        ds.episodes().len(),
        data_bytes as f64 / (1 << 20) as f64
    );
    println!(
        "by content: {} acknowledged, lost {lost}, duplicated {duplicated}, in the dataset but \
         never sent {foreign}, receipt ids not the upload's hash {wrong_id}",
        receipts.len()
    );
    if lost > 0
        || duplicated > 0
        || foreign > 0
        || wrong_id > 0
        || receipts.len() != total
        || ds.episodes().len() != total
        || !ledger_agrees
    {
        bail!("FAILED: the dataset does not hold every acknowledged upload exactly once");
    }
    println!("ok: every acknowledged upload is in the dataset exactly once, by content");
    Ok(())
}
