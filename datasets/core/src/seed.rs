//! Per-task random streams of a run.

/// The seed of task `task` in a run seeded `seed` (splitmix64 of both, so neighbouring seeds
/// and tasks get unrelated streams). Every stage that draws at random (batch sampling, torch's
/// generator, memoVB's moves) re-seeds from it when a task starts, so a task's draws depend
/// only on (seed, task) and on state a checkpoint holds: a resumed or continued run draws
/// exactly what an uninterrupted one does.
pub fn task_seed(seed: u64, task: usize) -> u64 {
    let mut z = seed
        .wrapping_add(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((task as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of torch's generator before optimisation step `step` of task `task`: the
/// trainer re-seeds before every step, so the random stream of a step (diffusion noise, the
/// VAE's samples) depends only on (seed, task, step), and a run resumed mid-task from a
/// checkpoint draws exactly what an uninterrupted one does.
pub fn step_seed(seed: u64, task: usize, step: usize) -> u64 {
    task_seed(task_seed(seed, task) ^ 0x5354_4550_5345_4544, step)
}

/// The seed of memoVB's moves in knowledge round `round` of task `task` (re-seeded every
/// round, for the same reason as [`step_seed`]).
pub fn round_seed(seed: u64, task: usize, round: usize) -> u64 {
    task_seed(task_seed(seed, task).rotate_left(32), round)
}

/// The timestamp of the continual dataflow: (position of the task in the stream, round of
/// knowledge updates within the task), packed as `position << 32 | round` so that timely's
/// order on `u64` is the lexicographic order of the pair (timely's root scope needs a
/// timestamp of its own, and differential's arrangements take `u64` as it is). Round 0
/// carries a task's data; round r + 1 starts once the knowledge snapshot of round r is back
/// at the trainer (the feedback edge's summary is `1`: the next round).
pub type TaskRound = u64;

/// The timestamp of round `round` of the task at stream position `position`.
pub fn task_round(position: usize, round: usize) -> TaskRound {
    ((position as u64) << 32) | (round as u64 & 0xFFFF_FFFF)
}

/// The stream position of a timestamp.
pub fn position_of(time: TaskRound) -> usize {
    (time >> 32) as usize
}

/// The round of a timestamp.
pub fn round_of(time: TaskRound) -> usize {
    (time & 0xFFFF_FFFF) as usize
}
