//! Entity paths of the recording, in one place so the sink, its tests and readers agree.

/// Training loss terms: `train/loss/<term>`.
pub fn loss(term: &str) -> String {
    format!("train/loss/{}", part(term))
}

/// The number of knowledge components over time (the ellipsoids live at [`COMPONENTS`]).
pub const COMPONENT_COUNT: &str = "knowledge/num_components";
/// The projected latents (Points3D).
pub const LATENTS: &str = "knowledge/latents";
/// The projected components (Ellipsoids3D).
pub const COMPONENTS: &str = "knowledge/components";
/// Where the task annotation context is logged (it covers everything below it).
pub const KNOWLEDGE: &str = "knowledge";
/// The success matrix as a tensor (stages x tasks).
pub const SUCCESS_MATRIX: &str = "eval/success_matrix";

/// A deployment's command of one joint: `deploy/command/<joint>`.
pub fn deploy_command(joint: &str) -> String {
    format!("deploy/command/{}", part(joint))
}

/// A deployment's robot state, one entry: `deploy/state/<name>`.
pub fn deploy_state(name: &str) -> String {
    format!("deploy/state/{}", part(name))
}

/// The knowledge component a deployed policy is in.
pub const DEPLOY_COMPONENT: &str = "deploy/knowledge_component";
/// What a deployment's safety layer and watchdog did (text log).
pub const DEPLOY_EVENTS: &str = "deploy/events";

/// The samples' expert activations mapped to 2-D (t-SNE), coloured and labelled by task.
pub const EXPERT_MAP: &str = "experts/map";

/// Mean routing weights per expert of one task: `experts/usage/<task>`.
pub fn expert_usage(task: &str) -> String {
    format!("experts/usage/{}", part(task))
}

/// Predicted action chunks of one task: `actions/<task>/predicted`.
pub fn predicted(task: &str) -> String {
    format!("actions/{}/predicted", part(task))
}

/// Demonstrated action chunks of one task: `actions/<task>/demonstrated`.
pub fn demonstrated(task: &str) -> String {
    format!("actions/{}/demonstrated", part(task))
}

/// Success rate of one task over stages: `eval/success/<task>`.
pub fn success(task: &str) -> String {
    format!("eval/success/{}", part(task))
}

/// A name as one entity-path part: letters, digits, `_`, `-` and `.` are kept, anything else
/// (spaces, `/`, quotes of instruction-named tasks) becomes `_`, so a name never splits or
/// breaks a path.
pub fn part(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() { "_".to_string() } else { s }
}
