//! Presets validate, bad values are rejected naming field and value, JSON round-trips.
mod common;

use stellar_policy::{DataSpec, Error, PolicyConfig, Variant};

#[test]
fn presets_validate_and_match_the_paper_table() {
    for v in [
        Variant::Er,
        Variant::WoVae,
        Variant::WoKs,
        Variant::TStellar,
        Variant::TsStellar,
    ] {
        PolicyConfig::cpu_small(common::tiny_spec(), v)
            .validate()
            .expect("cpu_small validates");
        common::paper_cfg(DataSpec::libero(), v)
            .validate()
            .expect("paper validates");
    }
    let t = common::paper_cfg(DataSpec::libero(), Variant::TStellar);
    assert_eq!(
        (
            t.width,
            t.transformer.layers,
            t.transformer.heads,
            t.transformer.mlp_hidden
        ),
        (1024, 12, 8, 1024)
    );
    assert_eq!(
        (t.moe.experts, t.moe.top_k, t.moe.router_hidden_layers),
        (4, 2, 1)
    );
    assert_eq!(
        (
            t.vae.latent_dim,
            t.chunk,
            t.vae.task_encoder_layers,
            t.vae.decoder_layers
        ),
        (10, 10, 4, 3)
    );
    assert_eq!(
        (
            t.transformer.attn_dropout,
            t.transformer.resid_dropout,
            t.transformer.mlp_dropout
        ),
        (0.3, 0.1, 0.1)
    );
    assert_eq!(
        (
            t.action_head.hidden_layers,
            t.action_head.hidden,
            t.loss.beta_kl
        ),
        (1, 1024, 0.001)
    );
    let ts = common::paper_cfg(DataSpec::libero(), Variant::TsStellar);
    assert_eq!(
        (ts.vae.task_encoder_layers, ts.vae.skill_encoder_layers),
        (2, 2)
    );
}

fn field_of(e: Error) -> (String, String) {
    match e {
        Error::Config { field, value, .. } => (field, value),
        other => panic!("expected a config error, got {other}"),
    }
}

#[test]
fn validate_names_field_and_value() {
    let mut c = common::tiny_cfg(Variant::TStellar);
    c.transformer.heads = 3;
    assert_eq!(
        field_of(c.validate().expect_err("must fail")),
        ("transformer.heads".into(), "3".into())
    );
    let mut c = common::tiny_cfg(Variant::TStellar);
    c.moe.top_k = 5;
    assert_eq!(
        field_of(c.validate().expect_err("must fail")),
        ("moe.top_k".into(), "5".into())
    );
    let mut c = common::tiny_cfg(Variant::TStellar);
    c.transformer.attn_dropout = 1.5;
    assert_eq!(
        field_of(c.validate().expect_err("must fail")),
        ("transformer.attn_dropout".into(), "1.5".into())
    );
    let mut c = common::tiny_cfg(Variant::TStellar);
    c.data.cameras[1].height = 2;
    assert_eq!(
        field_of(c.validate().expect_err("must fail")),
        ("data.cameras[1].height".into(), "2".into())
    );
    let mut c = common::tiny_cfg(Variant::TStellar);
    c.edm.sigma_max = 1e-4;
    let msg = c.validate().expect_err("must fail").to_string();
    assert!(
        msg.contains("edm.sigma_max") && msg.contains("0.0001"),
        "{msg}"
    );
}

#[test]
fn json_round_trip_and_unknown_fields() {
    let c = common::tiny_cfg(Variant::TsStellar);
    let json = serde_json::to_string(&c).expect("serialises");
    assert_eq!(PolicyConfig::from_json(&json).expect("parses"), c);
    assert!(
        json.contains("\"variant\":\"ts_stellar\"") && json.contains("\"routing\":\"full\""),
        "{json}"
    );
    let bad = json.replacen("\"chunk\":10", "\"chunk\":10,\"chunks\":3", 1);
    let err = PolicyConfig::from_json(&bad)
        .expect_err("unknown field")
        .to_string();
    assert!(err.contains("chunks"), "{err}");
}
