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
