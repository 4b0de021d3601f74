//! Configuration: presets, overrides, and errors that name the key and the file.

#![allow(clippy::unwrap_used)]

use stellar::config::{ConfigError, PolicyVariant, StellarConfig, Variant};
use stellar_knowledge::ModelKind;
use stellar_policy::DeviceSpec;

#[test]
fn paper_preset_is_the_papers_table() {
    let c = StellarConfig::preset("paper").unwrap();
    assert_eq!(
        (
            c.model.width,
            c.model.transformer.layers,
            c.model.transformer.heads
        ),
        (1024, 12, 8)
    );
    assert_eq!((c.model.moe.experts, c.model.moe.top_k), (4, 2));
    assert_eq!((c.model.vae.latent_dim, c.model.chunk), (10, 10));
    assert_eq!(c.knowledge.gamma0, 5.0);
    assert_eq!(c.knowledge.sf, 1e-5);
    assert_eq!(c.knowledge.birth_threshold, Some(10));
    assert_eq!(c.model.loss.beta_kl, 0.001);
    assert_eq!((c.train.lr, c.train.weight_decay), (1e-4, 0.05));
    assert_eq!(
        (c.train.schedule.batch_size, c.train.schedule.steps_per_task),
        (128, 10_000)
    );
    assert_eq!(c.train.replay_fraction, 0.01);
    assert_eq!(c.knowledge.model, ModelKind::Dpmm);
}

#[test]
fn cpu_small_preset_is_valid_and_small() {
    let c = StellarConfig::preset("cpu-small").unwrap();
    assert_eq!(c.device, DeviceSpec::Cpu);
    assert!(c.model.width <= 128 && c.model.transformer.layers <= 4);
}

#[test]
fn a_file_overrides_single_keys_of_its_preset() {
    let c = StellarConfig::from_toml(
        "preset = \"paper\"\nvariant = \"er\"\n[train]\nsteps_per_task = 20\n",
        "run.toml",
    )
    .unwrap();
    assert_eq!(c.variant, Variant::Continual(PolicyVariant::Er));
    assert_eq!(c.train.schedule.steps_per_task, 20);
    assert_eq!(
        c.train.schedule.batch_size, 128,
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
    let e = error("[train]\nlearnig_rate = 3\n");
    assert!(
        e.contains("run.toml") && e.contains("train.learnig_rate"),
        "{e}"
    );
    let e = error("[knowledge]\nlpas = 3\n");
    assert!(e.contains("run.toml") && e.contains("lpas"), "{e}");
    let e = error("learning_rate = 3\n");
    assert!(e.contains("run.toml") && e.contains("learning_rate"), "{e}");
}

#[test]
fn out_of_range_values_name_the_key_and_the_file() {
    let e = error("[model.moe]\ntop_k = 5\n");
    assert!(
        e.contains("run.toml") && e.contains("model.moe.top_k") && e.contains("5"),
        "{e}"
    );
    let e = error("[model.transformer]\nheads = 5\n");
    assert!(e.contains("model.transformer.heads"), "{e}");
    let e = error("[train]\nreplay_fraction = 1.5\n");
    assert!(e.contains("train.replay_fraction"), "{e}");
    let e = error("[train]\nlr = 0.0\n");
    assert!(e.contains("train.lr"), "{e}");
    let e = error("[train]\nsteps_per_task = 0\n");
    assert!(e.contains("train.steps_per_task"), "{e}");
    let e = error("[train]\nk_know = 0\n");
    assert!(e.contains("train.k_know") && e.contains("T-Stellar"), "{e}");
    let e = error("[eval]\nepisodes_per_task = 0\n");
    assert!(e.contains("eval.episodes_per_task"), "{e}");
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
        ("[eval]\nworkers = 0\n", "eval.workers"),
        (
            "[eval]\nexecute = 11\n[model]\nchunk = 10\n",
            "eval.execute",
        ),
        (
            "[train]\nsteps_per_task = 100\nwarmup_steps = 100\n",
            "train.warmup_steps",
        ),
        ("[train]\nlr_min_ratio = 1.5\n", "train.lr_min_ratio"),
        ("[model]\nema_decay = 1.0\n", "model.ema_decay"),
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

#[test]
fn keys_of_the_old_layout_name_their_new_place_and_the_file() {
    for (text, old, new) in [
        (
            "[model]\nlayers = 3\n",
            "model.layers",
            "model.transformer.layers",
        ),
        ("[model]\ntop_k = 1\n", "model.top_k", "model.moe.top_k"),
        (
            "[model]\nsemantic_top_k = 1\n",
            "model.semantic_top_k",
            "model.knowledge.top_k",
        ),
        (
            "[model]\nvision_channels = [8]\n",
            "model.vision_channels",
            "model.vision.channels",
        ),
        (
            "[train]\nbeta_kl = 0.1\n",
            "train.beta_kl",
            "model.loss.beta_kl",
        ),
        (
            "[replay]\nfraction = 0.1\n",
            "replay.fraction",
            "train.replay_fraction",
        ),
    ] {
        let e = error(text);
        assert!(
            e.contains("run.toml")
                && e.contains(&format!("`{old}`"))
                && e.contains(&format!("`{new}`")),
            "{e}"
        );
    }
    let e = error("[model]\nimage_size = 64\n");
    assert!(
        e.contains("model.image_size") && e.contains("dataset"),
        "{e}"
    );
}

#[test]
fn the_run_seed_is_the_only_seed() {
    let e = error("[knowledge]\nseed = 3\n");
    assert!(e.contains("knowledge.seed") && e.contains("`seed`"), "{e}");
    let e = error("[train]\nseed = 3\n");
    assert!(e.contains("train.seed"), "{e}");
    let c = StellarConfig::from_toml("seed = 7\n", "run.toml").unwrap();
    assert_eq!((c.train.seed, c.knowledge.seed), (7, 7));
    assert_eq!(stellar::setup::knowledge_config(&c).seed, 7);
    assert_eq!(stellar::setup::trainer_config(&c).seed, 7);
}

#[test]
fn the_resolved_paper_preset_shows_every_key() {
    let text = StellarConfig::preset("paper").unwrap().to_toml();
    for key in [
        "variant = \"t_stellar\"",
        "[model.transformer]",
        "[model.edm]",
        "sigma_max",
        "[model.text]",
        "alpha",
        "count_tol",
        "grad_clip",
        "replay_fraction",
        "steps_per_task",
    ] {
        assert!(text.contains(key), "{key} missing from\n{text}");
    }
    assert!(
        !text.contains("\nseed = 0\n[") && text.matches("seed = ").count() == 1,
        "{text}"
    );
}

#[test]
fn variants_parse_as_the_configuration_spells_them() {
    let c = StellarConfig::from_toml("variant = \"multitask\"\n", "run.toml").unwrap();
    assert_eq!(c.variant, Variant::Multitask);
    assert_eq!(c.variant.policy(), PolicyVariant::TStellar);
    let c = StellarConfig::from_toml(
        "variant = \"ts_stellar\"\n[knowledge]\nmodel = \"hdp\"\n",
        "run.toml",
    )
    .unwrap();
    assert_eq!(c.variant, Variant::Continual(PolicyVariant::TsStellar));
    assert!(c.to_toml().contains("variant = \"ts_stellar\""));
}
