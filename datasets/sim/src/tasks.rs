//! The Meta-World task table the simulator server uses (`python/metaworld_tasks.json`, the one
//! file both sides read): which tasks the backend knows, by environment name or instruction.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use stellar_data::Task;

const TABLE: &str = include_str!("../python/metaworld_tasks.json");

#[derive(serde::Deserialize)]
struct Table {
    instructions: BTreeMap<String, String>,
}

fn instructions() -> &'static BTreeMap<String, String> {
    static PARSED: OnceLock<BTreeMap<String, String>> = OnceLock::new();
    PARSED.get_or_init(|| {
        serde_json::from_str::<Table>(TABLE)
            .map(|t| t.instructions)
            .unwrap_or_default()
    })
}

/// Whether the Meta-World backend knows `task`: by its name (`drawer-close-v3`) or, for a
/// dataset that carries only the instruction, by the instruction the backend gives that task.
pub fn metaworld_knows(task: &Task) -> bool {
    let table = instructions();
    task.name.as_deref().is_some_and(|n| table.contains_key(n))
        || table.values().any(|i| *i == task.instruction)
}
