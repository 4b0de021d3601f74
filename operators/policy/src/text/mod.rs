//! Frozen text encoders behind one trait, so the paper's CLIP text tower (not obtainable here)
//! and all-MiniLM-L6-v2 are interchangeable, and a cache that encodes each instruction once.

mod minilm;

use std::collections::HashMap;

use tch::Tensor;

use crate::error::{Error, Result};

pub use minilm::{MiniLm, minilm_model_dir};

/// A frozen sentence encoder.
pub trait TextEncoder {
    /// Size of one sentence embedding.
    fn dim(&self) -> i64;
    /// The embedding `[dim]` (CPU, float32, no gradient) of one sentence.
    fn encode(&self, text: &str) -> Result<Tensor>;
}

/// Encodes each distinct instruction once and serves it from memory afterwards.
#[derive(Debug)]
pub struct CachedTextEncoder<E> {
    inner: E,
    cache: HashMap<String, Tensor>,
}

impl<E: TextEncoder> CachedTextEncoder<E> {
    /// Wraps an encoder with an empty cache.
    pub fn new(inner: E) -> Self {
        CachedTextEncoder {
            inner,
            cache: HashMap::new(),
        }
    }

    /// The embedding `[dim]` of `text`, encoded on first use.
    pub fn embed(&mut self, text: &str) -> Result<Tensor> {
        if let Some(t) = self.cache.get(text) {
            return Ok(t.shallow_clone());
        }
        let t = self.inner.encode(text)?;
        if t.size() != [self.inner.dim()] {
            return Err(Error::shape(
                "text embedding",
                format!("[{}]", self.inner.dim()),
                t.size(),
            ));
        }
        self.cache.insert(text.to_owned(), t.shallow_clone());
        Ok(t)
    }

    /// Embeddings `[B, dim]` of a batch of instructions (the policy's `Observation::lang`).
    pub fn embed_batch(&mut self, texts: &[&str]) -> Result<Tensor> {
        let rows = texts
            .iter()
            .map(|t| self.embed(t))
            .collect::<Result<Vec<_>>>()?;
        if rows.is_empty() {
            return Err(Error::shape("instructions", "at least one", 0));
        }
        Ok(Tensor::stack(&rows, 0))
    }

    /// Number of distinct instructions encoded so far.
    pub fn len(&self) -> usize {
        self.cache.len()
    }

    /// Whether nothing has been encoded yet.
    pub fn is_empty(&self) -> bool {
        self.cache.is_empty()
    }

    /// The wrapped encoder.
    pub fn inner(&self) -> &E {
        &self.inner
    }
}
