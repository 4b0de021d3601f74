//! Configuration: presets, overrides, and errors that name the key and the file.

#![allow(clippy::unwrap_used)]

use stellar::config::{ConfigError, KnowledgeModel, StellarConfig, Variant};

#[test]
fn paper_preset_is_the_papers_table() {
    let c = StellarConfig::preset("paper").unwrap();
    assert_eq!(
        (c.model.width, c.model.layers, c.model.heads),
        (1024, 12, 8)
    );
    assert_eq!((c.model.experts, c.model.top_k), (4, 2));
    assert_eq!((c.model.latent_dim, c.model.chunk), (10, 10));
    assert_eq!(c.knowledge.gamma0, 5.0);
    assert_eq!(c.knowledge.sf, 1e-5);
    assert_eq!(c.knowledge.birth_threshold, 10);
    assert_eq!(c.train.beta_kl, 0.001);
    assert_eq!((c.train.lr, c.train.weight_decay), (1e-4, 0.05));
    assert_eq!((c.train.batch_size, c.train.steps_per_task), (128, 10_000));
    assert_eq!(c.replay.fraction, 0.01);
    assert_eq!(c.knowledge.model, KnowledgeModel::Dpmm);
}

#[test]
fn cpu_small_preset_is_valid_and_small() {
    let c = StellarConfig::preset("cpu-small").unwrap();
    assert_eq!(c.device, "cpu");
    assert!(c.model.width <= 128 && c.model.layers <= 4);
}

#[test]
fn a_file_overrides_single_keys_of_its_preset() {
    let c = StellarConfig::from_toml(
        "preset = \"paper\"\nvariant = \"er\"\n[train]\nsteps_per_task = 20\n",
        "run.toml",
    )
    .unwrap();
    assert_eq!(c.variant, Variant::Er);
    assert_eq!(c.train.steps_per_task, 20);
    assert_eq!(
        c.train.batch_size, 128,
        "untouched keys keep the preset's value"
    );
    assert_eq!(c.model.width, 1024);
}

#[test]
fn resolved_config_round_trips_through_toml() {
    let c = StellarConfig::preset("paper").unwrap();
    let again = StellarConfig::from_toml(&c.to_toml(), "rendered").unwrap();
    assert_eq!(c, again);
}

fn error(text: &str) -> String {
    StellarConfig::from_toml(text, "run.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn unknown_keys_name_the_key_and_the_file() {
    let e = error("[model]\nwidht = 3\n");
    assert!(e.contains("run.toml") && e.contains("widht"), "{e}");
    let e = error("learning_rate = 3\n");
    assert!(e.contains("run.toml") && e.contains("learning_rate"), "{e}");
}

#[test]
fn out_of_range_values_name_the_key_and_the_file() {
    let e = error("[model]\ntop_k = 5\n");
    assert!(
        e.contains("run.toml") && e.contains("model.top_k") && e.contains("5"),
        "{e}"
    );
    let e = error("[model]\nheads = 5\n");
    assert!(e.contains("model.heads"), "{e}");
    let e = error("[replay]\nfraction = 1.5\n");
    assert!(e.contains("replay.fraction"), "{e}");
    let e = error("[knowledge]\ngamma0 = -1.0\n");
    assert!(e.contains("knowledge.gamma0"), "{e}");
    let e = error("device = \"tpu\"\n");
    assert!(e.contains("device"), "{e}");
    let e = error("[train]\nbatch_size = 0\n");
    assert!(e.contains("train.batch_size"), "{e}");
    let e = error("variant = \"t_stellar\"\n[knowledge]\nmodel = \"hdp\"\n");
    assert!(e.contains("knowledge.model"), "{e}");
}

#[test]
fn values_that_cannot_run_are_refused_naming_the_key_and_the_file() {
    for (text, key) in [
        ("[train]\nsteps_per_task = 0\n", "train.steps_per_task"),
        ("[eval]\nepisodes_per_task = 0\n", "eval.episodes_per_task"),
        ("[eval]\nmax_steps = 0\n", "eval.max_steps"),
        (
            "variant = \"t_stellar\"\n[train]\nn_max = 0\n",
            "train.n_max",
        ),
        (
            "variant = \"ts_stellar\"\n[train]\nk_know = 0\n",
            "train.k_know",
        ),
        (
            "variant = \"multitask\"\n[train]\nn_max = 0\n",
            "train.n_max",
        ),
    ] {
        let e = error(text);
        assert!(e.contains("run.toml") && e.contains(key), "{text}: {e}");
    }
    // ER has no knowledge space: n_max = 0 is fine there.
    StellarConfig::from_toml("variant = \"er\"\n[train]\nn_max = 0\n", "run.toml").unwrap();
}

#[test]
fn wrong_types_and_bad_toml_are_errors() {
    let e = error("[train]\nlr = \"fast\"\n");
    assert!(e.contains("run.toml") && e.contains("`train.lr`"), "{e}");
    assert!(error("[train\n").contains("run.toml"));
    let e = error("preset = \"huge\"\n");
    assert!(e.contains("huge") && e.contains("cpu-small"), "{e}");
    let e = error("variant = \"magic\"\n");
    assert!(e.contains("magic"), "{e}");
}

#[test]
fn missing_file_names_the_path() {
    let e = StellarConfig::from_file(std::path::Path::new("/no/such/stellar.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Io { .. }));
    assert!(e.to_string().contains("/no/such/stellar.toml"));
}
