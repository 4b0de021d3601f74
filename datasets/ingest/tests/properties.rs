//! Property tests of the upload path (proptest, a fixed number of cases from a fixed seed, so
//! CI's run is bounded and repeatable): random bytes, and valid recordings mutated (bytes
//! flipped, cut short, a run of random bytes written over or inserted, a region repeated),
//! are sent to the service over HTTP. Every answer is a 4xx naming the problem, or, for a
//! mutation that left a readable recording, an acceptance; never a 5xx, never a dropped
//! connection, and the service answers a status request after every case and takes a good
//! upload at the end.
#![allow(clippy::unwrap_used)]

mod common;

use std::sync::atomic::{AtomicUsize, Ordering};

use common::{call, config, start, status_ok};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use stellar_ingest::HttpLimits;

/// Cases of each property: enough to reach every part of the file (header, schemas,
/// channels, chunks, messages, the summary and footer), quick enough for CI (seconds).
const CASES: u32 = 300;

/// One change to a recording's bytes.
#[derive(Clone, Debug)]
enum Mutation {
    /// XOR the byte at (position modulo the length) with a non-zero value.
    Flip(usize, u8),
    /// Keep only the first (position modulo the length) bytes.
    Cut(usize),
    /// Write these bytes over the file from a position.
    Overwrite(usize, Vec<u8>),
    /// Insert these bytes at a position.
    Insert(usize, Vec<u8>),
    /// Repeat a region (start, length) right after itself.
    Repeat(usize, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<usize>(), 1..=255u8).prop_map(|(p, x)| Mutation::Flip(p, x)),
        1 => any::<usize>().prop_map(Mutation::Cut),
        2 => (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(p, b)| Mutation::Overwrite(p, b)),
        1 => (any::<usize>(), prop::collection::vec(any::<u8>(), 1..64))
            .prop_map(|(p, b)| Mutation::Insert(p, b)),
        1 => (any::<usize>(), 1..256usize).prop_map(|(p, n)| Mutation::Repeat(p, n)),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    if bytes.is_empty() {
        return;
    }
    let at = |p: usize, len: usize| p % len;
    match m {
        Mutation::Flip(p, x) => {
            let i = at(*p, bytes.len());
            bytes[i] ^= x;
        }
        Mutation::Cut(p) => bytes.truncate(at(*p, bytes.len())),
        Mutation::Overwrite(p, b) => {
            let i = at(*p, bytes.len());
            for (k, v) in b.iter().enumerate() {
                if let Some(slot) = bytes.get_mut(i + k) {
                    *slot = *v;
                }
            }
        }
        Mutation::Insert(p, b) => {
            let i = at(*p, bytes.len() + 1);
            bytes.splice(i..i, b.iter().copied());
        }
        Mutation::Repeat(p, n) => {
            let i = at(*p, bytes.len());
            let end = (i + n).min(bytes.len());
            let region = bytes[i..end].to_vec();
            bytes.splice(end..end, region);
        }
    }
}

/// A runner with a fixed seed: the same cases on every run.
fn runner() -> TestRunner {
    TestRunner::new_with_rng(
        Config {
            cases: CASES,
            failure_persistence: None,
            max_shrink_iters: 64,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    )
}

/// Tallies of one property's answers.
#[derive(Default)]
struct Tally {
    sent: AtomicUsize,
    refused: AtomicUsize,
    accepted: AtomicUsize,
}

#[test]
fn random_and_mutated_recordings_are_refused_with_a_4xx_never_a_crash() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(
        dir.path(),
        HttpLimits {
            robot_upload_burst: 100_000,
            ..HttpLimits::default()
        },
    ));
    let url = server.url("/v1/episodes");
    // Answers the service owes a bad upload: 400 (empty), 413 (too large), 422 (unreadable,
    // or over a limit), 409 (a task or stream state it cannot take).
    let check = |bytes: &[u8], tally: &Tally| -> Result<(), TestCaseError> {
        let (code, body) = call("POST", &url, Some("tok-1"), Some(bytes));
        tally.sent.fetch_add(1, Ordering::Relaxed);
        match code {
            200 | 201 => {
                tally.accepted.fetch_add(1, Ordering::Relaxed);
            }
            400 | 409 | 413 | 422 => {
                let msg = body["error"].as_str().unwrap_or_default();
                prop_assert!(!msg.is_empty() && msg.len() < 4096, "{code}: {body}");
                tally.refused.fetch_add(1, Ordering::Relaxed);
            }
            _ => prop_assert!(false, "{} bytes: answered {code}: {body}", bytes.len()),
        }
        status_ok(&server);
        Ok(())
    };

    // Random bytes, some starting with MCAP's magic so the reader goes past the first check.
    let random = Tally::default();
    let magic = b"\x89MCAP0\r\n";
    runner()
        .run(
            &(any::<bool>(), prop::collection::vec(any::<u8>(), 0..4096)),
            |(with_magic, tail)| {
                let mut bytes = if with_magic {
                    magic.to_vec()
                } else {
                    Vec::new()
                };
                bytes.extend(tail);
                check(&bytes, &random)
            },
        )
        .unwrap();
    assert_eq!(random.accepted.load(Ordering::Relaxed), 0);

    // Valid recordings (1 to 3 joints, 2 to 60 frames), each mutated 1 to 4 times.
    let mutated = Tally::default();
    runner()
        .run(
            &(
                1..=3usize,
                2..=60u64,
                prop::collection::vec(mutation(), 1..=4),
            ),
            |(joints, frames, mutations)| {
                let names: Vec<String> = (0..joints).map(|j| format!("j{j}")).collect();
                let mut bytes = common::recording_of(
                    "Open the drawer.",
                    &names,
                    frames,
                    |k, j| ((k as f64 * 0.1 + j as f64).sin(), k as f64),
                    &[],
                );
                for m in &mutations {
                    apply(&mut bytes, m);
                }
                check(&bytes, &mutated)
            },
        )
        .unwrap();
    let (sent, refused, accepted) = (
        random.sent.load(Ordering::Relaxed) + mutated.sent.load(Ordering::Relaxed),
        random.refused.load(Ordering::Relaxed) + mutated.refused.load(Ordering::Relaxed),
        mutated.accepted.load(Ordering::Relaxed),
    );
    eprintln!(
        "properties: {sent} uploads ({CASES} random, {CASES} mutated): {refused} refused with a 4xx, \
         {accepted} mutated ones still readable and accepted, 0 other answers; status answered after each"
    );
    assert_eq!(sent, 2 * CASES as usize);
    assert_eq!(refused + accepted, sent);
    // Most mutations break the file: the property is about those.
    assert!(refused > sent / 2, "{refused} of {sent} refused");

    // The service still takes a good upload.
    let good = common::recording_of(
        "Fold the towel.",
        &["j0".to_string()],
        30,
        |k, _| (k as f64, -(k as f64)),
        &[],
    );
    let (code, body) = call("POST", &url, Some("tok-2"), Some(&good));
    assert_eq!(code, 201, "{body}");
}
