//! The closed loop of a deployment: observations in, the policy's action chunks out through
//! the safety layer and the watchdog, one command per control tick, every command and event
//! recorded.
//!
//! An episode starts from the robot's first state: the safety layer is anchored at its
//! measured positions (so the first command moves from where the robot is, within the speed
//! and acceleration limits, not from the home pose), and without a usable first state the
//! episode refuses to start ([`Error::Anchor`], nothing sent).
//!
//! Each tick: take the newest observation; the watchdog counts it fresh only when the robot's
//! own stamp advanced (a repeated or older stamp is no observation, recorded once as
//! [`DeployEvent::Stale`]); a malformed or non-finite state holds, is recorded
//! ([`DeployEvent::BadState`]) and stops the episode, e-stop latched; a simulator's success or
//! end stops the episode; then by the fresh observation's age ([`Watchdog`]): fresh, the next
//! row of the current chunk goes out through the [`RobotSink`] (a new chunk is asked for when
//! the current one is used up, from the newest observation); `hold_after` old, the joints
//! come to rest and hold (and the chunk is dropped: it was planned for a world that moved
//! on); `stop_after` old, the e-stop engages (latched) and the episode stops. A non-finite
//! action is refused and latches the e-stop; a chunk of the wrong width is refused and stops
//! the episode. Ticks are at least a control period apart: a late tick (a slow policy) is
//! followed a period later, never by a burst of catch-up ticks.

use std::collections::VecDeque;
use std::path::PathBuf;

use serde::Serialize;

use crate::clock::Clock;
use crate::embodiment::Embodiment;
use crate::error::{Error, Result};
use crate::mcap_log::McapLog;
use crate::robot::{Robot, RobotObservation};
use crate::safety::SafeCommand;
use crate::safety_config::SafetyConfig;
use crate::sink::RobotSink;
use crate::transport::{CommandTransport, JointCommand};
use crate::watchdog::{Arrival, Freshness, Watchdog};
use crate::wire::STATE_TOPIC;

/// The policy as a deployment drives it.
pub trait ChunkSource {
    /// Called at the start of each episode with its seed.
    fn reset(&mut self, seed: u64) -> std::result::Result<(), String>;
    /// The next chunk of actions (rows in the embodiment's action layout) for `observation`.
    fn next_chunk(
        &mut self,
        observation: &RobotObservation,
    ) -> std::result::Result<Vec<Vec<f32>>, String>;
    /// The knowledge component the policy is in (largest responsibility for its latest
    /// latent), when it has a knowledge space.
    fn knowledge_component(&self) -> Option<usize> {
        None
    }
}

/// Something the safety layer or the watchdog did at a tick (recorded as JSON on the deploy
/// log's event topic).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum DeployEvent {
    /// An episode started, the safety layer anchored at the robot's first state.
    Start {
        /// Tick.
        tick: u64,
        /// The episode's seed.
        seed: u64,
        /// Where the safety layer starts: the robot's measured positions (embodiment joint
        /// order, clamped into the limits).
        start_pose: Vec<f64>,
    },
    /// A state arrived whose stamp is not later than the newest counted one (a stuck or
    /// reordered stream): it is no observation. Recorded once per run of such states.
    Stale {
        /// Tick.
        tick: u64,
        /// Its stamp.
        stamp_ns: u64,
        /// The newest stamp that counted.
        last_stamp_ns: u64,
    },
    /// A state arrived malformed or non-finite: the joints come to rest and hold, and the
    /// episode stops, e-stop latched.
    BadState {
        /// Tick.
        tick: u64,
        /// What was wrong with it.
        reason: String,
    },
    /// A command went out changed: joints clamped to their position limits, cut by the
    /// velocity limit, cut by the acceleration limit.
    Limited {
        /// Tick.
        tick: u64,
        /// Joints clamped to a position limit.
        clamped: Vec<String>,
        /// Joints cut by the velocity limit.
        rate_limited: Vec<String>,
        /// Joints cut by the acceleration limit.
        accel_limited: Vec<String>,
    },
    /// The observation is `hold_after` old: the last safe position is held.
    Hold {
        /// Tick.
        tick: u64,
        /// Age of the newest observation, ms.
        age_ms: f64,
    },
    /// The observation is `stop_after` old: stopped, e-stop latched.
    Stop {
        /// Tick.
        tick: u64,
        /// Age of the newest observation, ms.
        age_ms: f64,
    },
    /// A command was refused (non-finite value, wrong width, e-stop engaged).
    Refused {
        /// Tick.
        tick: u64,
        /// Why.
        reason: String,
    },
    /// The policy failed: e-stop latched.
    PolicyFailed {
        /// Tick.
        tick: u64,
        /// Its error.
        message: String,
    },
    /// The simulator reports the task done.
    Success {
        /// Tick.
        tick: u64,
    },
}

/// One tick as an observer sees it (the Rerun view).
#[derive(Debug)]
pub struct Tick<'a> {
    /// Tick number of the deployment (across episodes).
    pub tick: u64,
    /// The clock's time.
    pub now_ns: u64,
    /// The newest observation.
    pub observation: Option<&'a RobotObservation>,
    /// Joint names of the command (embodiment order).
    pub joints: &'a [String],
    /// The command sent this tick (embodiment joint order), if one was.
    pub command: Option<&'a [f64]>,
    /// What happened.
    pub events: &'a [DeployEvent],
    /// The policy's knowledge component.
    pub component: Option<usize>,
}

/// Watches every tick (the Rerun view); `()` watches nothing.
pub trait DeployObserver {
    /// Called once per tick.
    fn on_tick(&mut self, tick: &Tick<'_>);
}

impl DeployObserver for () {
    fn on_tick(&mut self, _tick: &Tick<'_>) {}
}

/// How an episode ended.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct EpisodeOutcome {
    /// Its seed.
    pub seed: u64,
    /// The simulator reported success.
    pub success: bool,
    /// Policy actions sent (what a step limit counts).
    pub steps: usize,
    /// Ticks in all.
    pub ticks: u64,
    /// Hold commands sent.
    pub holds: usize,
    /// Commands refused.
    pub refused: usize,
    /// Joint-steps clamped, cut by the velocity limit, cut by the acceleration limit.
    pub limited: [usize; 3],
    /// Why the episode stopped early (watchdog, bad state, e-stop, refusal), if it did.
    pub stopped: Option<String>,
}

/// The robot behind the sink, each command sent also written to the deploy log.
#[derive(Debug)]
pub struct Recorded<R> {
    robot: R,
    log: Option<McapLog>,
}

impl<R: CommandTransport> CommandTransport for Recorded<R> {
    fn send(&mut self, command: &JointCommand) -> Result<()> {
        self.robot.send(command)?;
        match &mut self.log {
            Some(log) => log.send(command),
            None => Ok(()),
        }
    }

    fn finish(&mut self) -> Result<()> {
        self.robot.finish()?;
        match &mut self.log {
            Some(log) => log.finish(),
            None => Ok(()),
        }
    }
}

/// A robot driven by a policy at the embodiment's control rate, under the safety layer.
pub struct Deployment<R: Robot, C: Clock> {
    sink: RobotSink<Recorded<R>>,
    safety: SafetyConfig,
    clock: C,
    joints: Vec<String>,
    state_names: Vec<String>,
    /// When the next tick is due (the clock's time).
    next_tick_ns: u64,
    tick: u64,
    period_ns: u64,
}

impl<R: Robot, C: Clock> std::fmt::Debug for Deployment<R, C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Deployment")
            .field("embodiment", &self.sink.embodiment().name)
            .field("tick", &self.tick)
            .finish_non_exhaustive()
    }
}

impl<R: Robot, C: Clock> Deployment<R, C> {
    /// A deployment of `embodiment` on `robot` with `safety` (validated here), every command
    /// and event written to `log` when given, on `clock`.
    pub fn new(
        embodiment: Embodiment,
        safety: SafetyConfig,
        robot: R,
        log: Option<McapLog>,
        clock: C,
    ) -> Result<Self> {
        safety.validate()?;
        let period_ns = embodiment.period_ns();
        let joints = embodiment.joints().map(|j| j.name.clone()).collect();
        let state_names = robot.state_names();
        let sink = RobotSink::new(embodiment, Recorded { robot, log })?.with_safety(&safety);
        let next_tick_ns = clock.now_ns();
        Ok(Self {
            sink,
            safety,
            clock,
            joints,
            state_names,
            next_tick_ns,
            tick: 0,
            period_ns,
        })
    }

    /// The robot.
    pub fn robot(&self) -> &R {
        &self.sink.transport().robot
    }

    /// The robot, mutably (a simulator's next task).
    pub fn robot_mut(&mut self) -> &mut R {
        &mut self.sink.transport_mut().robot
    }

    /// The sink (its e-stop, its last command).
    pub fn sink(&self) -> &RobotSink<Recorded<R>> {
        &self.sink
    }

    /// Releases a latched e-stop (see [`RobotSink::reset`]).
    pub fn reset_estop(&mut self, measured: Option<&[f64]>) -> Result<()> {
        self.sink.reset(measured)
    }

    /// Ticks so far.
    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// Writes an MCAP metadata record into the deploy log (the task's instruction).
    pub fn write_metadata(
        &mut self,
        name: &str,
        entries: std::collections::BTreeMap<String, String>,
    ) -> Result<()> {
        match &mut self.sink.transport_mut().log {
            Some(log) => log.write_metadata(name, entries),
            None => Ok(()),
        }
    }

    /// Runs one episode of at most `max_steps` policy actions: see the module's doc. Errors
    /// are the robot link's and the log's, and [`Error::Anchor`] when the robot's first state
    /// is missing, malformed or out of range (nothing is sent then); what the safety layer
    /// refuses, and a bad state later on, end up in the outcome and the log.
    pub fn run_episode(
        &mut self,
        policy: &mut dyn ChunkSource,
        seed: u64,
        max_steps: usize,
        observer: &mut dyn DeployObserver,
    ) -> Result<EpisodeOutcome> {
        let mut out = EpisodeOutcome {
            seed,
            ..EpisodeOutcome::default()
        };
        let first = match self.sink.transport_mut().robot.start_episode(seed) {
            Ok(Some(o)) => o,
            Ok(None) => {
                return Err(Error::Anchor(
                    "no state from the robot at the episode's start".into(),
                ));
            }
            Err(Error::BadState(reason)) => {
                return Err(Error::Anchor(format!(
                    "the robot's first state is bad: {reason}"
                )));
            }
            Err(e) => return Err(e),
        };
        if let Err(reason) = check_observation(&first) {
            return Err(Error::Anchor(format!(
                "the robot's first state is bad: {reason}"
            )));
        }
        let start_pose = self.measured_pose(&first)?;
        self.sink.anchor(&start_pose)?;
        // The deadlines count from the first state's arrival, however long the robot took to
        // answer.
        let now = self.clock.now_ns();
        let mut watchdog = Watchdog::new(&self.safety, now);
        watchdog.observe(now, first.stamp_ns);
        self.record_state(now, &first)?;
        let mut latest = first;
        policy.reset(seed).map_err(Error::Policy)?;
        self.event(
            now,
            &DeployEvent::Start {
                tick: self.tick,
                seed,
                start_pose: self.sink.last_command().to_vec(),
            },
        )?;
        let mut chunk: VecDeque<Vec<f32>> = VecDeque::new();
        let mut holding = false;
        // States that arrived since the last fresh one without a later stamp.
        let mut stale = 0usize;
        loop {
            self.clock.sleep_until(self.next_tick_ns);
            let now = self.clock.now_ns();
            let tick = self.tick;
            let mut events = Vec::new();
            let mut sent: Option<SafeCommand> = None;
            let mut bad_state = None;
            match self.sink.transport_mut().robot.poll() {
                Ok(Some(o)) => match check_observation(&o) {
                    Err(reason) => bad_state = Some(reason),
                    Ok(()) => match watchdog.observe(now, o.stamp_ns) {
                        Arrival::Fresh => {
                            stale = 0;
                            self.record_state(now, &o)?;
                            latest = o;
                        }
                        Arrival::Stale { last_stamp_ns } => {
                            if stale == 0 {
                                events.push(DeployEvent::Stale {
                                    tick,
                                    stamp_ns: o.stamp_ns,
                                    last_stamp_ns,
                                });
                            }
                            stale += 1;
                        }
                    },
                },
                Ok(None) => {}
                Err(Error::BadState(reason)) => bad_state = Some(reason),
                Err(e) => return Err(e),
            }
            let (success, done) = (latest.success, latest.done);
            let over;
            if let Some(reason) = bad_state {
                // No state to act on: come to rest and hold this tick, then stop (a robot
                // whose state cannot be read is not one to keep driving).
                over = false;
                events.push(DeployEvent::BadState {
                    tick,
                    reason: reason.clone(),
                });
                match self.sink.send_hold_at(now) {
                    Ok(c) => {
                        out.holds += 1;
                        sent = Some(c);
                    }
                    Err(e) => self.refuse(tick, e, &mut events, &mut out)?,
                }
                let reason = format!("bad robot state: {reason}");
                self.sink.estop(&reason);
                out.stopped = Some(reason);
            } else {
                if success {
                    out.success = true;
                    events.push(DeployEvent::Success { tick });
                }
                over = success || done || out.steps >= max_steps;
            }
            if !over && out.stopped.is_none() {
                match watchdog.check(now) {
                    Freshness::Stop => {
                        let age_ms = watchdog.age_ns(now) as f64 * 1e-6;
                        let mut reason = format!(
                            "watchdog: no fresh observation for {age_ms:.1} ms (stop_after_ms = {})",
                            self.safety.stop_after_ms
                        );
                        if stale > 0
                            && let Some(last) = watchdog.last_stamp_ns()
                        {
                            reason = format!(
                                "{reason}; {stale} states arrived stamped no later than {last} ns"
                            );
                        }
                        self.sink.estop(&reason);
                        events.push(DeployEvent::Stop { tick, age_ms });
                        out.stopped = Some(reason);
                    }
                    Freshness::Hold => {
                        chunk.clear();
                        if !holding {
                            events.push(DeployEvent::Hold {
                                tick,
                                age_ms: watchdog.age_ns(now) as f64 * 1e-6,
                            });
                        }
                        holding = true;
                        match self.sink.send_hold_at(now) {
                            Ok(c) => {
                                out.holds += 1;
                                sent = Some(c);
                            }
                            Err(e) => self.refuse(tick, e, &mut events, &mut out)?,
                        }
                    }
                    Freshness::Fresh => {
                        holding = false;
                        if chunk.is_empty() {
                            match policy.next_chunk(&latest) {
                                Ok(c) if c.is_empty() => self.policy_failed(
                                    tick,
                                    "an empty chunk",
                                    &mut events,
                                    &mut out,
                                ),
                                Ok(c) => chunk = c.into(),
                                Err(m) => self.policy_failed(tick, &m, &mut events, &mut out),
                            }
                        }
                        if out.stopped.is_none()
                            && let Some(action) = chunk.pop_front()
                        {
                            match self.sink.send_step_at(&action, now) {
                                Ok(c) => {
                                    out.steps += 1;
                                    self.note_limits(tick, &c, &mut events, &mut out);
                                    sent = Some(c);
                                }
                                Err(e) => self.refuse(tick, e, &mut events, &mut out)?,
                            }
                        }
                    }
                }
            }
            for e in &events {
                self.event(now, e)?;
            }
            observer.on_tick(&Tick {
                tick,
                now_ns: now,
                observation: Some(&latest),
                joints: &self.joints,
                command: sent.as_ref().map(|c| c.positions.as_slice()),
                events: &events,
                component: policy.knowledge_component(),
            });
            self.tick += 1;
            out.ticks += 1;
            // The next tick a period after this one's schedule, and never sooner than a
            // period after this one ran: a late tick (a slow policy) is not followed by a
            // burst of catch-up ticks, each moving only a sliver of a period's step.
            self.next_tick_ns = (self.next_tick_ns + self.period_ns).max(now + self.period_ns);
            if over || out.stopped.is_some() {
                break;
            }
        }
        Ok(out)
    }

    /// Flushes the robot link and the log; returns the robot and the log's path.
    pub fn finish(self) -> Result<(R, Option<PathBuf>)> {
        let mut t = self.sink.finish()?;
        t.finish()?;
        let path = t.log.as_ref().map(|l| l.path().to_path_buf());
        Ok((t.robot, path))
    }

    /// Records a refused command (non-finite, wrong width, e-stopped) and stops the episode;
    /// any other error (the link, the log) is returned.
    fn refuse(
        &mut self,
        tick: u64,
        err: Error,
        events: &mut Vec<DeployEvent>,
        out: &mut EpisodeOutcome,
    ) -> Result<()> {
        match &err {
            Error::NonFinite { .. } | Error::EStopped { .. } => {
                out.stopped = Some(format!("e-stop: {err}"));
            }
            Error::ActionWidth { .. } => {
                out.stopped = Some(format!("refused: {err}"));
            }
            _ => return Err(err),
        }
        out.refused += 1;
        events.push(DeployEvent::Refused {
            tick,
            reason: err.to_string(),
        });
        Ok(())
    }

    fn policy_failed(
        &mut self,
        tick: u64,
        message: &str,
        events: &mut Vec<DeployEvent>,
        out: &mut EpisodeOutcome,
    ) {
        let reason = format!("the policy failed: {message}");
        self.sink.estop(&reason);
        events.push(DeployEvent::PolicyFailed {
            tick,
            message: message.to_string(),
        });
        out.stopped = Some(reason);
    }

    fn note_limits(
        &self,
        tick: u64,
        c: &SafeCommand,
        events: &mut Vec<DeployEvent>,
        out: &mut EpisodeOutcome,
    ) {
        out.limited[0] += c.clamped.len();
        out.limited[1] += c.rate_limited.len();
        out.limited[2] += c.accel_limited.len();
        if c.clamped.is_empty() && c.rate_limited.is_empty() && c.accel_limited.is_empty() {
            return;
        }
        let names = |v: &[usize]| v.iter().map(|&i| self.joints[i].clone()).collect();
        events.push(DeployEvent::Limited {
            tick,
            clamped: names(&c.clamped),
            rate_limited: names(&c.rate_limited),
            accel_limited: names(&c.accel_limited),
        });
    }

    fn event(&mut self, now: u64, event: &DeployEvent) -> Result<()> {
        let Some(log) = &mut self.sink.transport_mut().log else {
            return Ok(());
        };
        let text = serde_json::to_string(event)
            .map_err(|e| Error::Transport(format!("event as JSON: {e}")))?;
        log.write_event(now, &text)
    }

    /// The robot's measured positions in `o`, embodiment joint order: every joint must be in
    /// its pose.
    fn measured_pose(&self, o: &RobotObservation) -> Result<Vec<f64>> {
        self.joints
            .iter()
            .map(|name| {
                o.pose
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|&(_, v)| v)
                    .ok_or_else(|| {
                        Error::Anchor(format!(
                            "the robot's first state has no position for joint `{name}`"
                        ))
                    })
            })
            .collect()
    }

    fn record_state(&mut self, now: u64, o: &RobotObservation) -> Result<()> {
        let names = self.state_names.clone();
        let Some(log) = &mut self.sink.transport_mut().log else {
            return Ok(());
        };
        log.send(&JointCommand {
            topic: STATE_TOPIC.to_string(),
            stamp_ns: now,
            names,
            positions: o.state.iter().map(|&v| f64::from(v)).collect(),
        })
    }
}

/// Whether an observation can be acted on: every state value and measured position finite
/// (a robot implementation may not check; the deployment does not trust it to).
fn check_observation(o: &RobotObservation) -> std::result::Result<(), String> {
    if let Some(i) = o.state.iter().position(|v| !v.is_finite()) {
        return Err(format!("state value {i} is {}", o.state[i]));
    }
    if let Some((name, v)) = o.pose.iter().find(|(_, v)| !v.is_finite()) {
        return Err(format!("joint `{name}` is measured at {v}"));
    }
    Ok(())
}
