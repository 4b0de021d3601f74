//! all-MiniLM-L6-v2 in tch against the Python package's own sentence-transformers output.
//! Needs the project venv (scripts/bootstrap.sh): `$STELLAR_VENV/bin/python` runs
//! scripts/python/minilm_reference.py, and the weights come from the same installed wheel.

use std::path::PathBuf;
use std::process::Command;

use stellar_policy::text::minilm_model_dir;
use stellar_policy::{CachedTextEncoder, MiniLm, TextEncoder};
use tch::{Device, Tensor};

fn python() -> PathBuf {
    let venv = std::env::var_os("STELLAR_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/stellar/venv")
        });
    venv.join("bin/python")
}

#[derive(serde::Deserialize)]
struct Reference {
    sentences: Vec<String>,
    token_ids: Vec<Vec<i64>>,
    embeddings: Vec<Vec<f64>>,
}

#[test]
fn sentence_embeddings_match_sentence_transformers() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("minilm_reference.json");
    let script = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("../../scripts/python/minilm_reference.py");
    let status = Command::new(python())
        .arg(&script)
        .arg(&out)
        .status()
        .expect("run the venv's python (scripts/bootstrap.sh)");
    assert!(status.success(), "{} failed", script.display());
    let r: Reference =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("reference")).expect("json");
    let model =
        MiniLm::from_dir(&minilm_model_dir().expect("model dir"), Device::Cpu).expect("loads");
    assert_eq!(model.dim(), 384);
    let mut worst = 0.0f64;
    for ((s, ids), want) in r.sentences.iter().zip(&r.token_ids).zip(&r.embeddings) {
        assert_eq!(
            &model.token_ids(s).expect("tokenises"),
            ids,
            "token ids of {s:?}"
        );
        let got = model.encode(s).expect("encodes");
        let d = (got - Tensor::from_slice(want).to_kind(tch::Kind::Float))
            .abs()
            .max()
            .double_value(&[]);
        println!("{s:?}: max |diff| {d:.2e}");
        worst = worst.max(d);
    }
    assert!(worst < 1e-4, "max |diff| {worst}");
}

#[test]
fn cache_encodes_each_instruction_once() {
    let model =
        MiniLm::from_dir(&minilm_model_dir().expect("model dir"), Device::Cpu).expect("loads");
    let mut cache = CachedTextEncoder::new(model);
    let b = cache
        .embed_batch(&["open the drawer", "close the drawer", "open the drawer"])
        .expect("batch");
    assert_eq!(b.size(), [3, 384]);
    assert_eq!(cache.len(), 2);
    assert!(b.get(0).equal(&b.get(2)) && !b.get(0).equal(&b.get(1)));
    let n = b.get(1).norm().double_value(&[]);
    assert!((n - 1.0).abs() < 1e-5, "normalised: {n}");
}
