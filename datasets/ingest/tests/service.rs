//! The service in process on 127.0.0.1:0, over HTTPS with a certificate made here (rcgen),
//! driven by a real HTTP client (ureq): authentication (401, nothing written, tokens reloaded
//! without a restart), a non-MCAP upload refused with a message, the status endpoint, and
//! plain HTTP refused off loopback. Recordings that are valid MCAP are tested end to end in
//! `pipeline/tests/serve.rs` (written by the robot sink's MCAP log).
#![allow(clippy::unwrap_used)]

mod common;
use common::start;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use stellar_ingest::tokens::hash_token;
use stellar_ingest::{HttpLimits, IngestConfig, IngestService, TlsFiles, check_bind};
use stellar_mcap::RecordingLimits;

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(files_under(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

fn config(dir: &Path, tls: Option<TlsFiles>) -> IngestConfig {
    IngestConfig {
        dataset: dir.join("dataset"),
        spool: None,
        tokens: dir.join("tokens.toml"),
        bind: "127.0.0.1:0".parse().unwrap(),
        tls,
        episodes_per_task: Some(2),
        layout: common::joint_state_layout(),
        fps: Some(20),
        max_upload_bytes: 1 << 20,
        limits: RecordingLimits::default(),
        http: HttpLimits::default(),
        commit: stellar_ingest::CommitPolicy::default(),
    }
}

#[test]
fn https_with_a_self_signed_certificate_authenticates_and_refuses_bad_uploads() {
    let dir = tempfile::tempdir().unwrap();
    let cert = rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_string()]).unwrap();
    let tls = TlsFiles {
        cert: dir.path().join("cert.pem"),
        key: dir.path().join("key.pem"),
    };
    std::fs::write(&tls.cert, cert.cert.pem()).unwrap();
    std::fs::write(&tls.key, cert.signing_key.serialize_pem()).unwrap();
    let tokens = dir.path().join("tokens.toml");
    std::fs::write(
        &tokens,
        format!("[robots]\nr1 = \"{}\"\n", hash_token("secret-1")),
    )
    .unwrap();
    let cfg = config(dir.path(), Some(tls));
    let spool = cfg.spool_dir();
    let server = start(cfg);

    let root = ureq::tls::Certificate::from_der(cert.cert.der()).to_owned();
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .tls_config(
            ureq::tls::TlsConfig::builder()
                .root_certs(ureq::tls::RootCerts::Specific(Arc::new(vec![root])))
                .build(),
        )
        .build()
        .into();
    let url = |p: &str| format!("https://{}{p}", server.addr);
    let post = |token: Option<&str>, body: &[u8]| {
        let mut req = agent.post(url("/v1/episodes"));
        if let Some(t) = token {
            req = req.header("Authorization", format!("Bearer {t}"));
        }
        let mut resp = req.send(body).unwrap();
        (
            resp.status().as_u16(),
            resp.body_mut().read_to_string().unwrap(),
        )
    };

    // No token, a wrong token: 401, and nothing is written anywhere.
    assert_eq!(post(None, b"whatever").0, 401);
    let (code, body) = post(Some("secret-2"), b"whatever");
    assert_eq!(code, 401, "{body}");
    assert!(
        body.contains("not one of the tokens file's robots"),
        "{body}"
    );
    assert!(files_under(&spool).is_empty(), "{:?}", files_under(&spool));
    assert!(!dir.path().join("dataset").exists());

    // Not MCAP: 422 naming the upload and the problem; nothing kept.
    let (code, body) = post(Some("secret-1"), b"definitely not an MCAP file");
    assert_eq!(code, 422, "{body}");
    assert!(body.contains("not a readable MCAP file"), "{body}");
    let id = stellar_ingest::content_id(b"definitely not an MCAP file");
    assert!(body.contains(&format!("upload {id}")), "{body}");
    assert!(files_under(&spool).is_empty());

    // The tokens file is read again when it changes: robot r2 can now upload, r1 cannot.
    std::fs::write(
        &tokens,
        format!(
            "[robots]\nrobot-2 = \"{}\"\n[operators]\nops = \"{}\"\n",
            hash_token("secret-2"),
            hash_token("secret-ops")
        ),
    )
    .unwrap();
    assert_eq!(post(Some("secret-1"), b"x").0, 401);
    assert_eq!(post(Some("secret-2"), b"x").0, 422);

    // Status: per robot, what it did (the whole fleet, for an operator).
    let mut resp = agent
        .get(url("/v1/status"))
        .header("Authorization", "Bearer secret-ops")
        .call()
        .unwrap();
    assert_eq!(resp.status().as_u16(), 200);
    let status: serde_json::Value =
        serde_json::from_str(&resp.body_mut().read_to_string().unwrap()).unwrap();
    assert_eq!(status["robots"]["robot-2"]["rejected"], 1, "{status}");
    assert_eq!(status["robots"]["r1"]["rejected"], 1, "{status}");
    assert_eq!(status["dataset_episodes"], 0);
    assert!(status["learner"].is_null());

    // Plain HTTP to the TLS port gets no answer.
    let plain: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    assert!(
        plain
            .get(format!("http://{}/v1/status", server.addr))
            .call()
            .is_err()
    );
}

#[test]
fn plain_http_is_refused_off_loopback() {
    let e = check_bind(&"0.0.0.0:7878".parse().unwrap(), false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--bind") && e.contains("not a loopback address"),
        "{e}"
    );
    assert!(check_bind(&"0.0.0.0:7878".parse().unwrap(), true).is_ok());
    assert!(check_bind(&"127.0.0.1:0".parse().unwrap(), false).is_ok());
    assert!(check_bind(&"[::1]:0".parse().unwrap(), false).is_ok());
    // Through the service's start as well, before anything is opened.
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path(), None);
    cfg.bind = "0.0.0.0:0".parse().unwrap();
    let e = IngestService::open(cfg).err().unwrap().to_string();
    assert!(e.contains("not a loopback address"), "{e}");
    assert!(!dir.path().join("dataset.ingest").exists());
}
