//! From action-chunk samples to the policy's tensors.

use std::collections::BTreeMap;

use stellar_data::Image;
use stellar_policy::{Batch, CachedTextEncoder, Observation, TextEncoder};
use stellar_replay::ChunkSample;
use tch::{Device, Kind, Tensor};

use crate::error::{Error, Result};

/// Stacks same-shaped HWC u8 images into a `[B, 3, H, W]` float tensor in `[0, 1]`.
pub fn image_tensor(images: &[&Image], camera: &str, device: Device) -> Result<Tensor> {
    let first = images
        .first()
        .ok_or_else(|| Error::Data(format!("camera {camera}: no images")))?;
    let [h, w, c] = first.shape();
    let mut bytes = Vec::with_capacity(images.len() * h * w * c);
    for (i, im) in images.iter().enumerate() {
        if im.shape() != [h, w, c] {
            return Err(Error::Data(format!(
                "camera {camera}: image {i} is {:?}, image 0 is {:?}",
                im.shape(),
                [h, w, c]
            )));
        }
        bytes.extend_from_slice(im.data());
    }
    let dims = [images.len() as i64, h as i64, w as i64, c as i64];
    Ok(Tensor::from_slice(&bytes)
        .view(dims)
        .permute([0, 3, 1, 2])
        .to_kind(Kind::Float)
        .to_device(device)
        / 255.0)
}

/// The observation half of a batch: images per camera, proprio, language embeddings.
pub fn observation<E: TextEncoder>(
    samples: &[&ChunkSample],
    cameras: &[String],
    text: &mut CachedTextEncoder<E>,
    device: Device,
) -> Result<Observation> {
    let b = samples.len();
    if b == 0 {
        return Err(Error::Data("an empty batch".into()));
    }
    let mut images = BTreeMap::new();
    for camera in cameras {
        let ims = samples
            .iter()
            .map(|s| {
                s.images.get(camera).ok_or_else(|| {
                    Error::Data(format!(
                        "episode {} frame {} has no image `{camera}` (it has {:?})",
                        s.episode,
                        s.frame,
                        s.images.keys().collect::<Vec<_>>()
                    ))
                })
            })
            .collect::<Result<Vec<_>>>()?;
        images.insert(camera.clone(), image_tensor(&ims, camera, device)?);
    }
    let p = samples[0].state.len();
    let mut state = Vec::with_capacity(b * p);
    for s in samples {
        if s.state.len() != p {
            return Err(Error::Data(format!(
                "episode {} frame {}: state has {} values, expected {p}",
                s.episode,
                s.frame,
                s.state.len()
            )));
        }
        state.extend_from_slice(&s.state);
    }
    let proprio = Tensor::from_slice(&state)
        .view([b as i64, p as i64])
        .to_device(device);
    let instructions: Vec<&str> = samples
        .iter()
        .map(|s| s.task.instruction.as_str())
        .collect();
    let lang = text.embed_batch(&instructions)?.to_device(device);
    Ok(Observation {
        images,
        proprio,
        lang,
    })
}

/// A training batch: the observation and the demonstrated chunks `[B, chunk, A]`.
pub fn training_batch<E: TextEncoder>(
    samples: &[&ChunkSample],
    cameras: &[String],
    text: &mut CachedTextEncoder<E>,
    device: Device,
) -> Result<Batch> {
    let obs = observation(samples, cameras, text, device)?;
    let chunk = samples[0].chunk();
    let a = samples[0].action_dim;
    let mut actions = Vec::with_capacity(samples.len() * chunk * a);
    for s in samples {
        if s.action_dim != a || s.chunk() != chunk {
            return Err(Error::Data(format!(
                "episode {} frame {}: chunk {}x{} differs from {chunk}x{a}",
                s.episode,
                s.frame,
                s.chunk(),
                s.action_dim
            )));
        }
        actions.extend_from_slice(&s.actions);
    }
    let actions = Tensor::from_slice(&actions)
        .view([samples.len() as i64, chunk as i64, a as i64])
        .to_device(device);
    Ok(Batch { obs, actions })
}
