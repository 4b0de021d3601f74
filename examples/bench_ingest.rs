//! Load and faults for `stellar serve` (the fleet issue's benchmark, loopback only).
//!
//! 16 robots upload 20 episodes each, concurrently, to a real `stellar serve --ingest-only`
//! process; once a third of the uploads are acknowledged the server is killed with SIGKILL
//! (uploads are in flight), then started again on the same address while the robots retry.
//! Prints uploads/s and the latency quantiles, and checks that every acknowledged episode is
//! in the dataset exactly once (nothing acknowledged lost, nothing duplicated).
//!
//! ```sh
//! cargo build -p stellar --bin stellar --example bench_ingest
//! $CARGO_TARGET_DIR/debug/examples/bench_ingest [ROBOTS=16] [EPISODES=20] [FRAMES=100]
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use stellar::fleet::{Uploader, record_episode};
use stellar_data::Frame;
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

fn sha256_hex(bytes: &[u8]) -> anyhow::Result<String> {
    let mut child = Command::new("sha256sum")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()?;
    child.stdin.take().context("stdin")?.write_all(bytes)?;
    let out = child.wait_with_output()?;
    Ok(String::from_utf8(out.stdout)?[..64].to_string())
}

/// A smooth joint trajectory, different for every (robot, episode).
fn frames(robot: usize, episode: usize, n: usize) -> Vec<Frame> {
    let phase = (robot * 131 + episode * 17) as f32 * 0.01;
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

fn serve(bin: &Path, dir: &Path, port: u16) -> anyhow::Result<Child> {
    let mut child = Command::new(bin)
        .args(["serve", "--ingest-only"])
        .arg("--dataset")
        .arg(dir.join("dataset"))
        .arg("--tokens")
        .arg(dir.join("tokens.toml"))
        .args(["--bind", &format!("127.0.0.1:{port}"), "--fps", "80"])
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

fn main() -> anyhow::Result<()> {
    let robots = arg(1, 16)?;
    let episodes = arg(2, 20)?;
    let n_frames = arg(3, 100)?;
    let bin = stellar_bin()?;
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path();
    let mut tokens = String::from("[robots]\n");
    for r in 0..robots {
        tokens.push_str(&format!(
            "robot-{r} = \"sha256:{}\"\n",
            sha256_hex(format!("token-{r}").as_bytes())?
        ));
    }
    std::fs::write(dir.join("tokens.toml"), tokens)?;

    // Every episode recorded beforehand, so the clients only upload.
    let names: Vec<String> = (0..JOINTS).map(|j| format!("joint_{j}")).collect();
    let rec = dir.join("recorded");
    std::fs::create_dir_all(&rec)?;
    let mut uploads: Vec<Vec<Vec<u8>>> = Vec::new();
    let mut bytes_total = 0usize;
    for r in 0..robots {
        let mut mine = Vec::new();
        for e in 0..episodes {
            let path = rec.join(format!("r{r}_e{e}.mcap"));
            let bytes = record_episode(
                &path,
                TASKS[(r + e) % TASKS.len()],
                &frames(r, e, n_frames),
                (&names, &names),
                12_500_000,
            )?;
            bytes_total += bytes.len();
            mine.push(bytes);
        }
        uploads.push(mine);
    }
    let total = robots * episodes;
    println!(
        "bench_ingest: {robots} robots x {episodes} episodes ({n_frames} frames, {:.1} KiB each on average)",
        bytes_total as f64 / total as f64 / 1024.0
    );

    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let server = Arc::new(Mutex::new(serve(&bin, dir, port)?));
    let acked = Arc::new(AtomicUsize::new(0));
    // (id, end-to-end latency in s, attempts) of every acknowledged upload.
    let receipts = Arc::new(Mutex::new(Vec::<(String, f64, usize)>::new()));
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
                for bytes in mine {
                    let t0 = Instant::now();
                    let got = up.upload(&bytes)?;
                    let latency = t0.elapsed().as_secs_f64();
                    receipts
                        .lock()
                        .map_err(|_| anyhow::anyhow!("poisoned"))?
                        .push((got.id, latency, got.attempts));
                    acked.fetch_add(1, Ordering::SeqCst);
                }
                Ok(())
            })
        })
        .collect();

    // The fault: SIGKILL once a third is acknowledged, then a restart on the same address.
    while acked.load(Ordering::SeqCst) < total / 3 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let acked_at_kill = acked.load(Ordering::SeqCst);
    let killed_at = started.elapsed().as_secs_f64();
    {
        let mut s = server.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
        s.kill()?;
        s.wait()?;
    }
    let down = Instant::now();
    std::thread::sleep(Duration::from_millis(500));
    *server.lock().map_err(|_| anyhow::anyhow!("poisoned"))? = serve(&bin, dir, port)?;
    let downtime = down.elapsed().as_secs_f64();
    for c in clients {
        c.join()
            .map_err(|_| anyhow::anyhow!("an uploader panicked"))??;
    }
    let wall = started.elapsed().as_secs_f64();

    // Wait until everything spooled is appended, then read the dataset the service wrote.
    let wait = Instant::now();
    while pending(port) != Some(0) {
        if wait.elapsed() > Duration::from_secs(120) {
            bail!("the service did not append its spool in 120 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let appended = wait.elapsed().as_secs_f64();
    {
        let mut s = server.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
        s.kill()?;
        s.wait()?;
    }
    let root = dir.join("dataset");
    let ds = LeRobotDataset::open(&root)?;
    let ledger = stellar_ingest::Ledger::load(&root)?;
    let in_dataset: Vec<&str> = ledger.episodes.iter().map(|e| e.id.as_str()).collect();
    let distinct: BTreeSet<&str> = in_dataset.iter().copied().collect();
    let receipts = receipts.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
    let acknowledged: BTreeSet<&str> = receipts.iter().map(|(id, _, _)| id.as_str()).collect();
    let lost = acknowledged.difference(&distinct).count();
    let duplicated = in_dataset.len() - distinct.len();
    let retried = receipts.iter().filter(|(_, _, a)| *a > 1).count();
    let mut all: Vec<f64> = receipts.iter().map(|(_, l, _)| l * 1e3).collect();
    let mut first: Vec<f64> = receipts
        .iter()
        .filter(|(_, _, a)| *a == 1)
        .map(|(_, l, _)| l * 1e3)
        .collect();
    all.sort_by(f64::total_cmp);
    first.sort_by(f64::total_cmp);

    println!(
        "killed (SIGKILL) at {killed_at:.2} s with {acked_at_kill} of {total} acknowledged; \
         back after {downtime:.2} s"
    );
    println!(
        "uploads: {} acknowledged in {wall:.2} s = {:.1} uploads/s ({:.1} MiB/s), {retried} needed a retry",
        receipts.len(),
        receipts.len() as f64 / wall,
        bytes_total as f64 / wall / (1 << 20) as f64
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
        "dataset: {} episodes ({} distinct ids) appended {appended:.2} s after the last \
         acknowledgement; acknowledged {}: lost {lost}, duplicated {duplicated}",
        ds.episodes().len(),
        distinct.len(),
        acknowledged.len()
    );
    if lost > 0 || duplicated > 0 || acknowledged.len() != total || ds.episodes().len() != total {
        bail!("FAILED: the dataset does not hold every acknowledged upload exactly once");
    }
    println!("ok: every acknowledged upload is in the dataset exactly once");
    Ok(())
}
