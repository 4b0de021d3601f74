//! The Rerun recording of a continual run: what is logged where, on which timelines.

use std::time::Duration;

use ndarray::ArrayView2;
use rerun::{RecordingStream, RecordingStreamBuilder};
use stellar_knowledge::KnowledgeSnapshot;
use stellar_report::SuccessMatrix;

use crate::entity;
use crate::error::{Error, Result};
use crate::knowledge::{KnowledgeFrame, knowledge_frame};
use crate::palette;
use crate::target::SinkTarget;

/// Rerun application id of every Stellar recording (the viewer groups recordings by it).
pub const APPLICATION_ID: &str = "stellar";
/// Timeline of the global training step (counted across tasks).
pub const STEP_TIMELINE: &str = "step";
/// Timeline of the learning stage (task index).
pub const TASK_TIMELINE: &str = "task";
/// The contour at which components are drawn.
pub const N_SIGMA: f64 = 2.0;
/// How long closing waits for a live receiver to take the last messages.
const GRPC_FLUSH_TIMEOUT: Duration = Duration::from_secs(30);
/// How long dropping an unclosed live sink waits.
const GRPC_DROP_TIMEOUT: Duration = Duration::from_secs(5);

/// When something is logged: the global training step and the learning stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct At {
    /// Global training step (steps of all earlier tasks included).
    pub step: u64,
    /// Task (stage) index.
    pub task: usize,
}

/// A recording of one continual run, to an `.rrd` file or a live viewer.
pub struct RerunSink {
    pub(crate) rec: RecordingStream,
    target: SinkTarget,
}

impl std::fmt::Debug for RerunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RerunSink")
            .field("target", &self.target)
            .finish_non_exhaustive()
    }
}

impl RerunSink {
    /// Opens a recording named `name` (e.g. "T-Stellar seed 0") at `target`. A file's folder is
    /// created; a gRPC connection is made in the background (a missing receiver shows up as an
    /// error at [`Self::flush`] / [`Self::close`]).
    pub fn open(target: &SinkTarget, name: &str) -> Result<Self> {
        let builder = RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_name(name)
            // Logging is this sink's whole job: ignore a stray RERUN=off in the environment.
            .enabled(true)
            // The layout of a run (the viewer's own heuristics would split it by entity).
            .with_blueprint(crate::blueprint::run_blueprint());
        let opened = match target {
            SinkTarget::File(path) => {
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).map_err(|source| Error::Folder {
                        path: path.display().to_string(),
                        source,
                    })?;
                }
                builder.save(path)
            }
            SinkTarget::Grpc(url) => builder.connect_grpc_opts(url.clone()),
        };
        let rec = opened.map_err(|source| Error::Open {
            source: Box::new(source),
            target: target.to_string(),
        })?;
        Ok(Self {
            rec,
            target: target.clone(),
        })
    }

    /// Where this recording goes.
    pub fn target(&self) -> &SinkTarget {
        &self.target
    }

    fn at(&self, at: At) {
        self.rec
            .set_time_sequence(STEP_TIMELINE, i64::try_from(at.step).unwrap_or(i64::MAX));
        self.rec
            .set_time_sequence(TASK_TIMELINE, i64::try_from(at.task).unwrap_or(i64::MAX));
    }

    pub(crate) fn log<A: rerun::AsComponents + ?Sized>(&self, path: &str, data: &A) -> Result<()> {
        self.rec.log(path, data).map_err(|source| Error::Log {
            source: Box::new(source),
            entity: path.to_string(),
            target: self.target.to_string(),
        })
    }

    /// The task names, as the annotation context of the knowledge view and the expert map
    /// (class id = task index): logged once, static.
    pub fn log_tasks(&self, names: &[String]) -> Result<()> {
        if names.len() > usize::from(u16::MAX) {
            return Err(Error::input(
                "tasks",
                format!("{} tasks exceed Rerun's 16-bit class ids", names.len()),
            ));
        }
        let classes: Vec<rerun::ClassDescription> = names
            .iter()
            .enumerate()
            .map(|(i, n)| {
                let c = palette::color(i);
                rerun::ClassDescription::from((
                    i as u16,
                    n.as_str(),
                    rerun::Rgba32::from_unmultiplied_rgba(c[0], c[1], c[2], c[3]),
                ))
            })
            .collect();
        let context = rerun::AnnotationContext::new(classes);
        // The knowledge view and the expert map label their points by task.
        for path in [entity::KNOWLEDGE, entity::EXPERT_MAP] {
            self.rec
                .log_static(path, &context)
                .map_err(|source| Error::Log {
                    source: Box::new(source),
                    entity: path.to_string(),
                    target: self.target.to_string(),
                })?;
        }
        Ok(())
    }

    /// Training loss terms at one step, `train/loss/<name>` (e.g. `total`, `sm`, `kl`).
    pub fn log_losses(&self, at: At, terms: &[(&str, f64)]) -> Result<()> {
        self.at(at);
        for (name, value) in terms {
            self.log(&entity::loss(name), &rerun::Scalars::single(*value))?;
        }
        Ok(())
    }

    /// The number of knowledge components K.
    pub fn log_component_count(&self, at: At, k: usize) -> Result<()> {
        self.at(at);
        self.log(entity::COMPONENT_COUNT, &rerun::Scalars::single(k as f64))
    }

    /// Projects latents (n x D, row i of task `tasks[i]`) and the components of `snapshot` by
    /// the latents' PCA and logs them (see [`Self::log_knowledge_frame`]); returns the frame.
    pub fn log_knowledge(
        &self,
        at: At,
        latents: ArrayView2<f64>,
        tasks: &[usize],
        snapshot: &KnowledgeSnapshot,
    ) -> Result<KnowledgeFrame> {
        let frame = knowledge_frame(latents, tasks, snapshot, N_SIGMA)?;
        self.log_knowledge_frame(at, &frame)?;
        Ok(frame)
    }

    /// `knowledge/latents` (points coloured by component, class = task) and
    /// `knowledge/components` (one ellipsoid per component, coloured alike, labelled with its
    /// weight).
    pub fn log_knowledge_frame(&self, at: At, frame: &KnowledgeFrame) -> Result<()> {
        self.at(at);
        let f3 = |p: &[f64; 3]| p.map(|v| v as f32);
        let classes = frame
            .tasks
            .iter()
            .map(|&t| u16::try_from(t).unwrap_or(u16::MAX));
        let points = rerun::Points3D::new(frame.points.iter().map(f3))
            .with_colors(frame.components.iter().map(|&k| color(palette::color(k))))
            .with_class_ids(classes)
            .with_radii([0.02_f32]);
        self.log(entity::LATENTS, &points)?;
        let e = &frame.ellipsoids;
        let ellipsoids = rerun::Ellipsoids3D::from_centers_and_half_sizes(
            e.iter().map(|x| f3(&x.center)),
            e.iter().map(|x| f3(&x.half_sizes)),
        )
        .with_quaternions(
            e.iter()
                .map(|x| rerun::Quaternion::from_xyzw(x.quaternion.map(|v| v as f32))),
        )
        .with_colors((0..e.len()).map(|k| color(palette::color(k))))
        .with_labels(
            (0..e.len()).map(|k| format!("k{k} w={:.2}", frame.weights.get(k).unwrap_or(&0.0))),
        );
        self.log(entity::COMPONENTS, &ellipsoids)
    }

    /// The expert-activation map, `experts/map`: one 2-D point per sample (e.g. a t-SNE of
    /// its routing), coloured by its task (class id = task, the names of [`Self::log_tasks`]).
    pub fn log_expert_map(&self, at: At, points: &[[f64; 2]], tasks: &[usize]) -> Result<()> {
        if points.len() != tasks.len() || points.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::input(
                "expert map",
                format!("{} points (finite), {} tasks", points.len(), tasks.len()),
            ));
        }
        self.at(at);
        let map = rerun::Points2D::new(points.iter().map(|p| [p[0] as f32, p[1] as f32]))
            .with_colors(tasks.iter().map(|&t| color(palette::color(t))))
            .with_class_ids(tasks.iter().map(|&t| u16::try_from(t).unwrap_or(u16::MAX)))
            .with_radii([0.5_f32]);
        self.log(entity::EXPERT_MAP, &map)
    }

    /// Mean routing weight per expert of one task, `experts/usage/<task>` (a bar chart).
    pub fn log_expert_usage(&self, at: At, task: &str, usage: &[f64]) -> Result<()> {
        let path = entity::expert_usage(task);
        if usage.is_empty() || usage.iter().any(|v| !v.is_finite()) {
            return Err(Error::input(
                path,
                format!("expert usage must be non-empty and finite, got {usage:?}"),
            ));
        }
        self.at(at);
        self.log(&path, &rerun::BarChart::new(usage.to_vec()))
    }

    /// Predicted and demonstrated action chunks of one task (each chunk `T x A`, the same
    /// samples in the same order): `actions/<task>/predicted` and `.../demonstrated`, one line
    /// strip per (sample, action dimension) over the chunk's time steps, samples side by side,
    /// coloured by dimension (the demonstration faded).
    pub fn log_action_chunks(
        &self,
        at: At,
        task: &str,
        predicted: &[Vec<Vec<f32>>],
        demonstrated: &[Vec<Vec<f32>>],
    ) -> Result<()> {
        let pred_path = entity::predicted(task);
        let demo_path = entity::demonstrated(task);
        let pred = chunk_strips(&pred_path, predicted)?;
        let demo = chunk_strips(&demo_path, demonstrated)?;
        self.at(at);
        for (path, strips, faded) in [(&pred_path, pred, false), (&demo_path, demo, true)] {
            let colors: Vec<rerun::Color> = strips
                .iter()
                .map(|(d, _)| {
                    color(if faded {
                        palette::faded(*d)
                    } else {
                        palette::color(*d)
                    })
                })
                .collect();
            let labels: Vec<String> = strips.iter().map(|(d, _)| format!("a{d}")).collect();
            let lines = rerun::LineStrips2D::new(strips.into_iter().map(|(_, s)| s))
                .with_colors(colors)
                .with_labels(labels)
                .with_radii([if faded { 0.02_f32 } else { 0.01 }]);
            self.log(path, &lines)?;
        }
        Ok(())
    }

    /// The success matrix so far as a tensor `eval/success_matrix` (stages x tasks, NaN where
    /// not evaluated, range [0, 1]) and row `at.task`'s rates as `eval/success/<task>`.
    pub fn log_success(&self, at: At, matrix: &SuccessMatrix) -> Result<()> {
        let (stages, tasks) = (matrix.stages(), matrix.tasks().len());
        let cells: Vec<f64> = matrix
            .rows()
            .iter()
            .flat_map(|r| r.iter().map(|c| c.unwrap_or(f64::NAN)))
            .collect();
        let data = rerun::TensorData::new(
            vec![stages as u64, tasks as u64],
            rerun::TensorBuffer::F64(cells.into()),
        )
        .with_dim_names(["stage", "task"]);
        self.at(at);
        self.log(
            entity::SUCCESS_MATRIX,
            &rerun::Tensor::new(data).with_value_range([0.0, 1.0]),
        )?;
        if let Some(row) = matrix.rows().get(at.task) {
            for (name, cell) in matrix.tasks().iter().zip(row) {
                if let Some(v) = cell {
                    self.log(&entity::success(name), &rerun::Scalars::single(*v))?;
                }
            }
        }
        Ok(())
    }

    /// Sends everything logged so far: written to the file, or taken by the receiver (an error
    /// naming the URL when none answers within 30 s).
    pub fn flush(&self) -> Result<()> {
        let flushed = match &self.target {
            SinkTarget::File(_) => self.rec.flush_blocking(),
            SinkTarget::Grpc(_) => self.rec.flush_with_timeout(GRPC_FLUSH_TIMEOUT),
        };
        flushed.map_err(|source| Error::Flush {
            source: Box::new(source),
            target: self.target.to_string(),
        })
    }

    /// Flushes and closes the recording (an `.rrd` file gets its footer and is complete). A
    /// live receiver that is gone is an error naming the URL, after at most 30 s.
    pub fn close(mut self) -> Result<()> {
        let flushed = self.flush();
        if flushed.is_err() && matches!(self.target, SinkTarget::Grpc(_)) {
            self.abandon();
        } else {
            // Swapping the sink out drops it: the file sink writes its footer, the gRPC one
            // hangs up.
            self.rec.disconnect();
        }
        flushed
    }

    /// Leaves a gRPC stream that cannot deliver to the process's exit: disconnecting or
    /// dropping it would wait forever for a receiver that is not there.
    fn abandon(&mut self) {
        std::mem::forget(std::mem::replace(
            &mut self.rec,
            RecordingStream::disabled(),
        ));
    }
}

impl Drop for RerunSink {
    /// A sink dropped without [`RerunSink::close`] (a run that failed) must not hang the
    /// process on a receiver that went away.
    fn drop(&mut self) {
        if matches!(self.target, SinkTarget::Grpc(_))
            && self.rec.flush_with_timeout(GRPC_DROP_TIMEOUT).is_err()
        {
            self.abandon();
        }
    }
}

fn color(c: [u8; 4]) -> rerun::Color {
    rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3])
}

/// One strip per (sample, dimension): points `(s (T + 1) + t, a_t[d])`.
fn chunk_strips(path: &str, chunks: &[Vec<Vec<f32>>]) -> Result<Vec<(usize, Vec<[f32; 2]>)>> {
    let dim = chunks.first().and_then(|c| c.first()).map_or(0, Vec::len);
    let mut strips = Vec::new();
    let mut x0 = 0usize;
    for (s, chunk) in chunks.iter().enumerate() {
        if let Some((t, row)) = chunk
            .iter()
            .enumerate()
            .find(|(_, r)| r.len() != dim || r.iter().any(|v| !v.is_finite()))
        {
            return Err(Error::input(
                path,
                format!(
                    "chunk {s}, step {t}: {} values (expected {dim}, all finite)",
                    row.len()
                ),
            ));
        }
        for d in 0..dim {
            let strip = chunk
                .iter()
                .enumerate()
                .map(|(t, row)| [(x0 + t) as f32, row[d]])
                .collect();
            strips.push((d, strip));
        }
        x0 += chunk.len() + 1;
    }
    Ok(strips)
}
