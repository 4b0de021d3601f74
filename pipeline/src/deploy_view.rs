//! The Rerun view of a deployment: each tick's command, the robot's state, the knowledge
//! component the policy is in and the safety layer's events (`stellar_rerun::deploy`). A view,
//! not a result: a recording that fails is reported once and the deployment goes on.

use stellar_rerun::RerunSink;
use stellar_rerun::deploy::DeployFrame;
use stellar_robot::{DeployObserver, Tick};

/// Logs every tick of a deployment to a Rerun recording.
pub struct DeployView {
    sink: Option<RerunSink>,
    state_names: Vec<String>,
}

impl std::fmt::Debug for DeployView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeployView")
            .field("open", &self.sink.is_some())
            .finish_non_exhaustive()
    }
}

impl DeployView {
    /// The view into `sink` (none: nothing is logged); the state's entries are `state_names`.
    pub fn new(sink: Option<RerunSink>, state_names: Vec<String>) -> Self {
        Self { sink, state_names }
    }

    /// Flushes and closes the recording, reporting a failure.
    pub fn close(self) {
        if let Some(sink) = self.sink
            && let Err(e) = sink.close()
        {
            eprintln!("rerun: {e}");
        }
    }
}

impl DeployObserver for DeployView {
    fn on_tick(&mut self, tick: &Tick<'_>) {
        let Some(sink) = &self.sink else {
            return;
        };
        let events: Vec<String> = tick
            .events
            .iter()
            .map(|e| serde_json::to_string(e).unwrap_or_else(|_| format!("{e:?}")))
            .collect();
        let frame = DeployFrame {
            tick: tick.tick,
            joints: tick.joints,
            command: tick.command,
            state_names: &self.state_names,
            state: tick.observation.map(|o| o.state.as_slice()),
            component: tick.component,
            events: &events,
        };
        if let Err(e) = sink.log_deploy_tick(&frame) {
            eprintln!("rerun: {e}; the deployment goes on without its view");
            self.sink = None;
        }
    }
}
