//! Lazy episode streams.

use crate::episode::Episode;
use crate::error::Result;
use crate::feature::DatasetSpec;

/// A lazy stream of episodes: each `next()` reads or produces one episode, so a dataset is
/// never held in memory whole. Readers (LeRobot, HDF5, ...) and simulators implement it.
pub trait EpisodeSource: Iterator<Item = Result<Episode>> {
    /// What the episodes hold.
    fn spec(&self) -> &DatasetSpec;
}

/// An in-memory [`EpisodeSource`], for tests and for small recorded sets.
#[derive(Debug)]
pub struct VecSource {
    spec: DatasetSpec,
    episodes: std::vec::IntoIter<Episode>,
}

impl VecSource {
    /// Streams `episodes` in order under `spec`.
    pub fn new(spec: DatasetSpec, episodes: Vec<Episode>) -> Self {
        Self {
            spec,
            episodes: episodes.into_iter(),
        }
    }
}

impl Iterator for VecSource {
    type Item = Result<Episode>;

    fn next(&mut self) -> Option<Self::Item> {
        self.episodes.next().map(Ok)
    }
}

impl EpisodeSource for VecSource {
    fn spec(&self) -> &DatasetSpec {
        &self.spec
    }
}
