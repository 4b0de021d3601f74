//! Checkpoint round trip: same configuration, same parameters, same outputs.
mod common;

use stellar_policy::{Policy, StellarPolicy, Variant, checkpoint};
use tch::{Kind, Tensor};

#[test]
fn round_trip_restores_exact_outputs() {
    tch::manual_seed(11);
    let dir = tempfile::tempdir().expect("tempdir");
    for v in [Variant::TStellar, Variant::TsStellar, Variant::Er] {
        let cfg = common::tiny_cfg(v);
        let mut p = StellarPolicy::new(cfg.clone()).expect("builds");
        p.set_training(false);
        let path = dir.path().join(format!("{v:?}.safetensors"));
        checkpoint::save(&p, &path).expect("saves");
        assert_eq!(checkpoint::read_config(&path).expect("config"), cfg);
        let q = checkpoint::load(&path, None).expect("loads");
        assert_eq!(q.config(), &cfg);
        assert_eq!(q.num_parameters(), p.num_parameters());
        for (name, t) in p.var_store().variables() {
            let u = &q.var_store().variables()[&name];
            assert!(t.equal(u), "{name} differs");
        }
        let batch = common::random_batch(&cfg, 3);
        let sigma = Tensor::from_slice(&[0.02f32, 0.7, 20.0]);
        tch::manual_seed(99);
        let (la, da) = p.forward_at(&batch, Some(&sigma)).expect("forward");
        let a = p.predict_action_chunk(&batch.obs).expect("predict");
        tch::manual_seed(99);
        let (lb, db) = q.forward_at(&batch, Some(&sigma)).expect("forward");
        let b = q.predict_action_chunk(&batch.obs).expect("predict");
        assert_eq!(da, db);
        assert!(
            la.equal(&lb) && a.equal(&b),
            "{v:?}: outputs differ after reload"
        );
        assert!(a.abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }
}

#[test]
fn mismatched_or_foreign_files_are_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("junk.safetensors");
    std::fs::write(&path, b"not a safetensors file").expect("write");
    let e = checkpoint::load(&path, None).expect_err("junk").to_string();
    assert!(e.contains("junk.safetensors"), "{e}");
    // A plain tch save has no embedded configuration.
    let p = StellarPolicy::new(common::tiny_cfg(Variant::Er)).expect("builds");
    let plain = dir.path().join("plain.safetensors");
    p.var_store().save(&plain).expect("tch save");
    let e = checkpoint::load(&plain, None)
        .expect_err("no metadata")
        .to_string();
    assert!(
        e.contains("metadata") && e.contains("plain.safetensors"),
        "{e}"
    );
    let missing = checkpoint::load(&dir.path().join("absent.safetensors"), None)
        .expect_err("absent")
        .to_string();
    assert!(missing.contains("absent.safetensors"), "{missing}");
}
