//! The service as an attacker or a faulty fleet meets it, in process on 127.0.0.1 (plain HTTP;
//! raw sockets where a client misbehaves below HTTP, ureq otherwise):
//!
//! - authentication before the body: no or a wrong token is a 401 whatever the declared size
//!   (256 MiB), on every endpoint, before any body byte is sent; then a `Content-Length` over
//!   the limit is a 413, also before the body;
//! - roles: a robot cannot close a task or end the stream (403, and the stream goes on), an
//!   operator can; operators do not upload; a robot's status shows its own counters only;
//! - bounds: uploads at once and buffered bytes (503 with `Retry-After`); one robot's uploads
//!   in progress and its request rate (429 with `Retry-After`), the others going on;
//! - slow clients: headers never finished, a body that stalls (the connection closed, a 408),
//!   and a shutdown that does not wait for them past its grace;
//! - text: a 100,000-character task is a 422 naming the limit; an upload claiming another
//!   robot in its metadata is stored as its own robot's, with the service's `source`.
//!
//! The service answers other clients during and after each case.
#![allow(clippy::unwrap_used)]

mod common;
use common::{call, config, start, status_ok, wait_appended};

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use stellar_ingest::HttpLimits;

/// Short timeouts, so that the slow-client cases take seconds.
fn quick() -> HttpLimits {
    HttpLimits {
        header_timeout: Duration::from_secs(1),
        body_idle_timeout: Duration::from_secs(1),
        shutdown_grace: Duration::from_secs(1),
        ..HttpLimits::default()
    }
}

/// Opens a connection and sends `head` (request line and headers, as given).
fn raw(addr: SocketAddr, head: &str) -> TcpStream {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(head.as_bytes()).unwrap();
    s
}

/// Reads one response: status, headers (lowercase names), body.
fn response(s: &mut TcpStream) -> (u16, BTreeMap<String, String>, String) {
    let mut buf = Vec::new();
    let mut byte = [0u8; 1];
    while !buf.ends_with(b"\r\n\r\n") {
        let n = s.read(&mut byte).unwrap();
        assert!(
            n == 1,
            "connection closed mid-response: {:?}",
            String::from_utf8_lossy(&buf)
        );
        buf.push(byte[0]);
    }
    let head = String::from_utf8(buf).unwrap();
    let mut lines = head.lines();
    let code: u16 = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers: BTreeMap<String, String> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let len: usize = headers
        .get("content-length")
        .map_or(0, |v| v.parse().unwrap());
    let mut body = vec![0; len];
    s.read_exact(&mut body).unwrap();
    (code, headers, String::from_utf8(body).unwrap())
}

/// Whether the server closed the connection (EOF or reset) within `within`.
fn closed_within(s: &mut TcpStream, within: Duration) -> bool {
    s.set_read_timeout(Some(within)).unwrap();
    let mut b = [0u8; 256];
    loop {
        match s.read(&mut b) {
            Ok(0) => return true,
            Ok(_) => continue, // a 408 or similar before the close
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return false;
            }
            Err(_) => return true,
        }
    }
}

/// One episode as a robot records it: JointState state and command at 20 Hz for `frames`
/// steps, the instruction (and any extra keys) in the `task` metadata record.
fn recording(instruction: &str, frames: u64, extra: &[(&str, &str)]) -> Vec<u8> {
    common::recording_of(
        instruction,
        &["j1".to_string()],
        frames,
        |k, _| (k as f64 * 0.1, -(k as f64)),
        extra,
    )
}

#[test]
fn no_token_is_a_401_before_the_body_whatever_its_size() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(dir.path(), quick()));
    let huge = 256u64 << 20;
    for (method, path) in [
        ("POST", "/v1/episodes"),
        ("POST", "/v1/tasks/close"),
        ("GET", "/v1/status"),
        ("GET", "/v1/episodes/abc"),
        ("POST", "/v1/nowhere"),
    ] {
        for auth in [
            "",
            "Authorization: Bearer wrong\r\n",
            "Authorization: Basic dG9rLTE=\r\n",
        ] {
            // The body is declared and never sent: the answer must not wait for it.
            let mut s = raw(
                server.addr,
                &format!(
                    "{method} {path} HTTP/1.1\r\nHost: x\r\n{auth}Content-Length: {huge}\r\n\r\n"
                ),
            );
            let started = Instant::now();
            let (code, headers, body) = response(&mut s);
            assert_eq!(code, 401, "{method} {path} {auth:?}: {body}");
            assert_eq!(
                headers.get("www-authenticate").map(String::as_str),
                Some("Bearer")
            );
            assert!(started.elapsed() < Duration::from_secs(2));
        }
    }
    // Authenticated, a declared size over the limit is a 413, also before the body.
    for (path, token) in [("/v1/episodes", "tok-1"), ("/v1/tasks/close", "tok-ops")] {
        let mut s = raw(
            server.addr,
            &format!(
                "POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: bearer {token}\r\nContent-Length: {huge}\r\n\r\n"
            ),
        );
        let (code, _, body) = response(&mut s);
        assert_eq!(code, 413, "{path}: {body}");
        assert!(body.contains(&format!("{huge} bytes")), "{body}");
    }
    // A chunked upload (no declared size) that passes the limit is cut at the limit.
    let mut s = raw(
        server.addr,
        "POST /v1/episodes HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer tok-1\r\nTransfer-Encoding: chunked\r\n\r\n",
    );
    let chunk = vec![b'x'; 64 << 10];
    for _ in 0..17 {
        let mut piece = format!("{:x}\r\n", chunk.len()).into_bytes();
        piece.extend(&chunk);
        piece.extend(b"\r\n");
        if s.write_all(&piece).is_err() {
            break;
        }
    }
    let (code, _, body) = response(&mut s);
    assert_eq!(code, 413, "{body}");
    // Nothing was stored, and the service answers.
    assert!(!dir.path().join("dataset").exists());
    status_ok(&server);
    let (code, _) = call("GET", &server.url("/v1/status"), Some("tok-2"), None);
    assert_eq!(code, 200);
}

#[test]
fn only_operators_close_tasks_or_end_the_stream() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(dir.path(), quick()));
    let rec = recording("Open the drawer.", 20, &[]);
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&rec),
    );
    assert_eq!(code, 201, "{body}");
    let id = body["id"].as_str().unwrap().to_string();
    wait_appended(&server, &id);

    // A robot may not end the stream nor close a task: 403, and nothing changes.
    for req in [r#"{"end": true}"#, r#"{"tasks": ["Open the drawer."]}"#] {
        let (code, body) = call(
            "POST",
            &server.url("/v1/tasks/close"),
            Some("tok-1"),
            Some(req.as_bytes()),
        );
        assert_eq!(code, 403, "{body}");
        assert!(
            body["error"].as_str().unwrap().contains("operator"),
            "{body}"
        );
    }
    let (_, st) = call("GET", &server.url("/v1/status"), Some("tok-ops"), None);
    assert_eq!(st["ended"], false, "{st}");
    assert_eq!(st["tasks"][0]["state"], "open", "{st}");
    // New tasks still come in.
    let rec2 = recording("Fold the towel.", 21, &[]);
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-2"),
        Some(&rec2),
    );
    assert_eq!(code, 201, "{body}");
    // Operators do not upload.
    let rec3 = recording("Fold the towel.", 22, &[]);
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-ops"),
        Some(&rec3),
    );
    assert_eq!(code, 403, "{body}");

    // A robot's status: the tasks and its own counters only; an operator's: the whole fleet.
    let (code, st) = call("GET", &server.url("/v1/status"), Some("tok-2"), None);
    assert_eq!(code, 200);
    let robots: Vec<&String> = st["robots"].as_object().unwrap().keys().collect();
    assert_eq!(robots, ["r2"], "{st}");
    assert_eq!(st["tasks"].as_array().unwrap().len(), 2, "{st}");
    let (_, st) = call("GET", &server.url("/v1/status"), Some("tok-ops"), None);
    assert_eq!(st["robots"].as_object().unwrap().len(), 2, "{st}");

    // The operator ends the stream: a new task is then a 409.
    let (code, body) = call(
        "POST",
        &server.url("/v1/tasks/close"),
        Some("tok-ops"),
        Some(br#"{"tasks": ["Open the drawer."], "end": true}"#),
    );
    assert_eq!(code, 200, "{body}");
    assert_eq!(body["ended"], true);
    let rec4 = recording("Juggle.", 23, &[]);
    let (code, _) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&rec4),
    );
    assert_eq!(code, 409);
}

#[test]
fn uploads_at_once_and_buffered_bytes_are_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(
        dir.path(),
        HttpLimits {
            max_concurrent_uploads: 1,
            max_buffered_bytes: 100_000,
            body_idle_timeout: Duration::from_secs(20),
            ..quick()
        },
    ));
    let head = |len: usize| {
        format!(
            "POST /v1/episodes HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer tok-1\r\nContent-Length: {len}\r\n\r\n"
        )
    };
    // One upload in progress (its body half sent) holds the only slot.
    let mut first = raw(server.addr, &head(50_000));
    first.write_all(&[0; 1000]).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let mut second = raw(server.addr, &head(10));
    let (code, headers, body) = response(&mut second);
    assert_eq!(code, 503, "{body}");
    assert!(body.contains("max_concurrent_uploads"), "{body}");
    assert_eq!(headers.get("retry-after").map(String::as_str), Some("2"));
    status_ok(&server);
    // Finished (it is no MCAP: a 422), the slot is free again.
    first.write_all(&vec![0; 49_000]).unwrap();
    assert_eq!(response(&mut first).0, 422);
    let rec = recording("Open the drawer.", 20, &[]);
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&rec),
    );
    assert_eq!(code, 201, "{body}");
    drop(server);

    // Bytes: two uploads of 60 kB do not fit in 100 kB at once.
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(
        dir.path(),
        HttpLimits {
            max_buffered_bytes: 100_000,
            body_idle_timeout: Duration::from_secs(20),
            ..quick()
        },
    ));
    let mut first = raw(server.addr, &head(60_000));
    first.write_all(&[0; 1000]).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let mut second = raw(server.addr, &head(60_000));
    let (code, headers, body) = response(&mut second);
    assert_eq!(code, 503, "{body}");
    assert!(body.contains("max_buffered_bytes"), "{body}");
    assert!(headers.contains_key("retry-after"));
    first.write_all(&vec![0; 59_000]).unwrap();
    assert_eq!(response(&mut first).0, 422);
    let mut third = raw(server.addr, &head(60_000));
    third.write_all(&vec![0; 60_000]).unwrap();
    assert_eq!(response(&mut third).0, 422, "the budget was given back");
}

#[test]
fn one_robot_is_bounded_by_its_uploads_in_progress_and_its_rate_not_the_fleet() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(
        dir.path(),
        HttpLimits {
            max_uploads_per_robot: 2,
            robot_upload_burst: 4,
            // One a minute: nothing refills while the test runs.
            robot_uploads_per_minute: 1,
            body_idle_timeout: Duration::from_secs(20),
            ..quick()
        },
    ));
    let head = |token: &str, len: usize| {
        format!(
            "POST /v1/episodes HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\nContent-Length: {len}\r\n\r\n"
        )
    };
    // Two bodies of r1 that trickle in hold its two places.
    let mut slow: Vec<TcpStream> = (0..2)
        .map(|_| {
            let mut s = raw(server.addr, &head("tok-1", 50_000));
            s.write_all(&[0; 100]).unwrap();
            s
        })
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    // Its third is a 429 before any of its body is sent.
    let mut third = raw(server.addr, &head("tok-1", 10));
    let (code, headers, body) = response(&mut third);
    assert_eq!(code, 429, "{body}");
    assert!(body.contains("max_uploads_per_robot"), "{body}");
    assert_eq!(headers.get("retry-after").map(String::as_str), Some("2"));
    // The rest of the fleet is not held up.
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-2"),
        Some(&recording("Open the drawer.", 20, &[])),
    );
    assert_eq!(code, 201, "{body}");
    // One body finished (no MCAP: a 422), r1 has a place again.
    slow[0].write_all(&vec![0; 49_900]).unwrap();
    assert_eq!(response(&mut slow[0]).0, 422);
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&recording("Open the drawer.", 21, &[])),
    );
    assert_eq!(code, 201, "{body}");
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&recording("Open the drawer.", 22, &[])),
    );
    assert_eq!(code, 201, "{body}");
    // Its burst of 4 is spent (two slow bodies, two uploads; the 429 took none): a 429 saying
    // when the next is taken, however small the request.
    let mut over = raw(server.addr, &head("tok-1", 10));
    let (code, headers, body) = response(&mut over);
    assert_eq!(code, 429, "{body}");
    assert!(body.contains("robot_uploads_per_minute"), "{body}");
    let wait: u64 = headers["retry-after"].parse().unwrap();
    assert!((1..=60).contains(&wait), "Retry-After {wait}");
    // r2 still uploads; the service answers; the throttled requests are counted apart.
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-2"),
        Some(&recording("Open the drawer.", 23, &[])),
    );
    assert_eq!(code, 201, "{body}");
    let (_, st) = call("GET", &server.url("/v1/status"), Some("tok-ops"), None);
    assert_eq!(st["robots"]["r1"]["throttled"], 2, "{st}");
    assert_eq!(st["robots"]["r1"]["episodes"], 2, "{st}");
    assert_eq!(st["robots"]["r2"]["throttled"], 0, "{st}");
    drop(slow);
}

#[test]
fn slow_clients_are_closed_and_do_not_hold_up_the_service_or_its_shutdown() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(dir.path(), quick()));
    // 50 connections that never finish their headers, and 10 that send nothing at all.
    let mut slow: Vec<TcpStream> = (0..50)
        .map(|_| {
            raw(
                server.addr,
                "POST /v1/episodes HTTP/1.1\r\nHost: x\r\nAuthor",
            )
        })
        .collect();
    slow.extend((0..10).map(|_| raw(server.addr, "")));
    // The service answers others meanwhile.
    status_ok(&server);
    let started = Instant::now();
    for s in &mut slow {
        assert!(
            closed_within(s, Duration::from_secs(5)),
            "a connection without headers is still open after {:?}",
            started.elapsed()
        );
    }
    assert!(started.elapsed() < Duration::from_secs(5));
    // An idle keep-alive connection is closed as well.
    let mut idle = raw(
        server.addr,
        "GET /v1/status HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer tok-ops\r\n\r\n",
    );
    assert_eq!(response(&mut idle).0, 200);
    assert!(closed_within(&mut idle, Duration::from_secs(5)));

    // A body that stalls: a 408 once it has been silent for body_idle_timeout.
    let mut stalled = raw(
        server.addr,
        "POST /v1/episodes HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer tok-1\r\nContent-Length: 1000\r\n\r\n",
    );
    stalled.write_all(&[0; 10]).unwrap();
    let started = Instant::now();
    let (code, _, body) = response(&mut stalled);
    assert_eq!(code, 408, "{body}");
    assert!(body.contains("body_idle_timeout"), "{body}");
    assert!(started.elapsed() < Duration::from_secs(5));
    status_ok(&server);

    drop(server);

    // Shutdown does not wait past its grace (1 s) for a client still sending, however long
    // its body may take.
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(
        dir.path(),
        HttpLimits {
            body_idle_timeout: Duration::from_secs(60),
            ..quick()
        },
    ));
    let mut sending = raw(
        server.addr,
        "POST /v1/episodes HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer tok-1\r\nContent-Length: 100000\r\n\r\n",
    );
    sending.write_all(&[0; 10]).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let took = server.stop();
    assert!(
        took >= Duration::from_millis(900) && took < Duration::from_secs(4),
        "shutdown took {took:?}"
    );
    assert!(closed_within(&mut sending, Duration::from_secs(2)));
}

#[test]
fn text_limits_and_metadata_the_service_owns() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config(dir.path(), quick()));
    // A 100,000-character task: a 422 naming the limit, and nothing stored.
    let long = "a".repeat(100_000);
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&recording(&long, 20, &[])),
    );
    assert_eq!(code, 422, "{body}");
    let msg = body["error"].as_str().unwrap();
    assert!(
        msg.contains("max_instruction_chars") && msg.len() < 1000,
        "{msg}"
    );
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&recording("Open\u{1b}[2J the drawer.", 20, &[])),
    );
    assert_eq!(code, 422, "{body}");
    assert!(
        body["error"]
            .as_str()
            .unwrap()
            .contains("control character"),
        "{body}"
    );

    // Robot r1 claims to be robot-B, and a source of its choosing: the episode says r1 and the
    // service's own source, not the spool path.
    let rec = recording(
        "Open the drawer.",
        20,
        &[("robot", "robot-B"), ("source", "/etc/passwd")],
    );
    let (code, body) = call(
        "POST",
        &server.url("/v1/episodes"),
        Some("tok-1"),
        Some(&rec),
    );
    assert_eq!(code, 201, "{body}");
    let id = body["id"].as_str().unwrap().to_string();
    let index = wait_appended(&server, &id);
    drop(server);
    let ds = stellar_lerobot::LeRobotDataset::open(dir.path().join("dataset")).unwrap();
    let meta = &ds.episodes()[index].metadata;
    assert_eq!(meta["robot"], "r1", "{meta:?}");
    assert_eq!(
        meta["source"],
        format!("stellar-ingest upload {id}"),
        "{meta:?}"
    );
    let task = &meta["mcap_metadata"]["task"];
    assert_eq!(task["instruction"], "Open the drawer.", "{meta:?}");
    assert!(
        task.get("robot").is_none() && task.get("source").is_none(),
        "{meta:?}"
    );
    let text = serde_json::to_string(meta).unwrap();
    assert!(
        !text.contains("robot-B") && !text.contains("dataset.ingest"),
        "{text}"
    );
}
