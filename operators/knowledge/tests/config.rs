//! `KnowledgeConfig`: paper defaults, unknown fields rejected, `validate()` names the field.

use stellar_knowledge::{KnowledgeConfig, ModelKind, ObsKind};

#[test]
fn defaults_are_the_papers() {
    let c = KnowledgeConfig::default();
    assert_eq!((c.gamma0, c.gamma1, c.sf, c.kappa0), (5.0, 1.0, 1e-5, 1e-4));
    assert_eq!(c.effective_birth_threshold(), 10);
    let h = KnowledgeConfig {
        model: ModelKind::Hdp,
        ..c.clone()
    };
    assert_eq!(h.effective_birth_threshold(), 30);
    assert!(c.validate().is_ok());
}

#[test]
fn parses_partial_files_and_rejects_unknown_fields() {
    let c: KnowledgeConfig =
        serde_json::from_str(r#"{"model": "hdp", "obs": "full", "gamma0": 2.5}"#).expect("parse");
    assert_eq!(
        (c.model, c.obs, c.gamma0, c.laps),
        (ModelKind::Hdp, ObsKind::Full, 2.5, 10)
    );
    let e = serde_json::from_str::<KnowledgeConfig>(r#"{"gamma": 1}"#).expect_err("unknown");
    assert!(e.to_string().contains("unknown field `gamma`"), "{e}");
    let e =
        serde_json::from_str::<KnowledgeConfig>(r#"{"obs": "spherical"}"#).expect_err("variant");
    assert!(e.to_string().contains("spherical"), "{e}");
}

#[test]
fn validate_names_the_field_and_value() {
    let cases: Vec<(KnowledgeConfig, &str)> = vec![
        (
            KnowledgeConfig {
                sf: 0.0,
                ..Default::default()
            },
            "`sf`",
        ),
        (
            KnowledgeConfig {
                kappa0: f64::NAN,
                ..Default::default()
            },
            "`kappa0`",
        ),
        (
            KnowledgeConfig {
                batches: 0,
                ..Default::default()
            },
            "`batches`",
        ),
        (
            KnowledgeConfig {
                laps: 0,
                ..Default::default()
            },
            "`laps`",
        ),
        (
            KnowledgeConfig {
                birth_threshold: Some(0),
                ..Default::default()
            },
            "`birth_threshold`",
        ),
        (
            KnowledgeConfig {
                gamma1: -2.0,
                ..Default::default()
            },
            "got -2",
        ),
    ];
    for (c, needle) in cases {
        let e = c.validate().expect_err("invalid").to_string();
        assert!(e.contains(needle), "{e} should mention {needle}");
    }
}

#[test]
fn heaviest_keeps_the_largest_components_in_order() {
    use stellar_knowledge::KnowledgeSnapshot;
    let snap = KnowledgeSnapshot {
        format: stellar_knowledge::snapshot::SNAPSHOT_FORMAT,
        version: 7,
        model: stellar_knowledge::ModelKind::Dpmm,
        obs: stellar_knowledge::ObsKind::Diag,
        k: 4,
        d: 1,
        counts: vec![1.0, 5.0, 3.0, 5.0],
        means: vec![vec![0.0], vec![1.0], vec![2.0], vec![3.0]],
        variances: vec![vec![0.1], vec![0.2], vec![0.3], vec![0.4]],
        covariances: None,
        weights: vec![0.1, 0.4, 0.2, 0.25],
        elbo: None,
        ids: Vec::new(),
        slots: Vec::new(),
    };
    let top = snap.heaviest(2);
    assert_eq!(top.k, 2);
    assert_eq!(top.weights, vec![0.4, 0.25]);
    assert_eq!(top.means, vec![vec![1.0], vec![3.0]]);
    assert_eq!(top.variances, vec![vec![0.2], vec![0.4]]);
    assert_eq!(top.counts, vec![5.0, 5.0]);
    assert_eq!(top.version, 7);
    assert_eq!(snap.heaviest(4), snap);
    assert_eq!(snap.heaviest(10), snap);
}
