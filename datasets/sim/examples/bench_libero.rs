//! Step times of the LIBERO environment server, through the protocol as `stellar run`'s
//! evaluation drives it: server start, a task's first reset (its scene is built), later
//! resets, and steps in 10-action chunks, state only and with the two cameras of LeRobot's
//! LIBERO datasets at 128x128 (LIBERO's own) and 256x256 (HuggingFaceVLA/libero's).
//!
//! Usage: `cargo run --release -p stellar-sim --example bench_libero -- [STEPS]` (default 100
//! steps per setting). Needs LIBERO's environment: `scripts/libero-env.sh` (its python is
//! found through `$STELLAR_LIBERO_PYTHON` or the cache folder).

use std::time::Instant;

use anyhow::Result;
use stellar_data::{Environment, ResetRequest};
use stellar_sim::{SimClient, SimConfig};

const TASK: &str =
    "libero_10/LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket";

fn bench(label: &str, cfg: &SimConfig, steps: usize) -> Result<()> {
    let t = Instant::now();
    let mut env = SimClient::spawn(cfg)?;
    let spawn = t.elapsed().as_secs_f64();
    let t = Instant::now();
    env.reset(&ResetRequest::seeded(TASK, 0))?;
    let first = t.elapsed().as_secs_f64();
    let t = Instant::now();
    env.reset(&ResetRequest::seeded(TASK, 1))?;
    let reset = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut done = 0;
    while done < steps {
        // Small circular motions, gripper open: no success ends a chunk early.
        let chunk: Vec<Vec<f32>> = (done..done + 10)
            .map(|k| {
                let a = k as f32 * 0.2;
                vec![0.2 * a.cos(), 0.2 * a.sin(), 0.0, 0.0, 0.0, 0.0, -1.0]
            })
            .collect();
        done += env.step_chunk(&chunk)?.executed;
    }
    let step = t.elapsed().as_secs_f64() / done as f64;
    println!(
        "{label:<22} start {spawn:>5.1} s  first reset {first:>5.1} s  reset {reset:>5.2} s  \
         step {:>6.1} ms  ({:>5.1} steps/s)",
        step * 1e3,
        1.0 / step
    );
    env.shutdown()?;
    Ok(())
}

fn main() -> Result<()> {
    let steps: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(100);
    println!("LIBERO server, {TASK}, {steps} steps per setting in 10-action chunks");
    bench("state only", &SimConfig::libero().state_only(), steps)?;
    bench("2 cameras 128x128", &SimConfig::libero(), steps)?;
    let mut big = SimConfig::libero();
    big.image_size = [256, 256];
    bench("2 cameras 256x256", &big, steps)?;
    Ok(())
}
