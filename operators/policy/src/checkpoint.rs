//! Checkpoints: every parameter of a [`StellarPolicy`] as float32 safetensors, with the
//! [`PolicyConfig`] embedded as JSON in the file's metadata, so a file alone rebuilds the
//! network and restores exactly the same outputs.

use std::collections::HashMap;
use std::path::Path;

use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use tch::{Device, Kind, Tensor};

use crate::config::{DeviceSpec, PolicyConfig};
use crate::error::{Error, Result};
use crate::policy::StellarPolicy;

/// Metadata key holding the configuration JSON.
pub const CONFIG_KEY: &str = "stellar_policy_config";
/// Metadata key holding the format tag.
pub const FORMAT_KEY: &str = "format";
/// This crate's checkpoint format tag.
pub const FORMAT: &str = "stellar-policy-v1";

fn file_err(path: &Path, reason: impl std::fmt::Display) -> Error {
    Error::File {
        path: path.to_owned(),
        reason: reason.to_string(),
    }
}

/// Writes `policy`'s parameters and configuration to `path`.
pub fn save(policy: &StellarPolicy, path: &Path) -> Result<()> {
    let bytes = to_bytes(policy, path)?;
    std::fs::write(path, bytes).map_err(|source| Error::Io {
        context: "writing checkpoint".into(),
        path: path.to_owned(),
        source,
    })
}

/// The bytes [`save`] writes (errors name `path`, where they are meant to go).
pub fn to_bytes(policy: &StellarPolicy, path: &Path) -> Result<Vec<u8>> {
    let meta = HashMap::from([
        (
            CONFIG_KEY.to_owned(),
            serde_json::to_string(policy.config())?,
        ),
        (FORMAT_KEY.to_owned(), FORMAT.to_owned()),
    ]);
    tensors_to_bytes(policy.saved_variables(), meta, path)
}

/// Float32 tensors (on any device) and string metadata as safetensors bytes, sorted by name;
/// `path` names the file in errors. The optimiser's state is written the same way.
pub fn tensors_to_bytes(
    tensors: impl IntoIterator<Item = (String, Tensor)>,
    meta: HashMap<String, String>,
    path: &Path,
) -> Result<Vec<u8>> {
    let mut names: Vec<(String, Tensor)> = tensors.into_iter().collect();
    names.sort_by(|a, b| a.0.cmp(&b.0));
    let mut host: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(names.len());
    for (name, t) in names {
        if t.kind() != Kind::Float {
            return Err(file_err(
                path,
                format!("tensor {name} is {:?}, only float32 is saved", t.kind()),
            ));
        }
        let t = t.detach().to_device(Device::Cpu).contiguous();
        let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        let values = Vec::<f32>::try_from(t.flatten(0, -1))?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        host.push((name, shape, bytes));
    }
    let mut views = Vec::with_capacity(host.len());
    for (name, shape, bytes) in &host {
        let view = TensorView::new(Dtype::F32, shape.clone(), bytes)
            .map_err(|e| file_err(path, format!("{name}: {e}")))?;
        views.push((name.clone(), view));
    }
    safetensors::serialize(views, Some(meta)).map_err(|e| file_err(path, e))
}

/// Copies the float32 tensor `name` of the safetensors file `st` (read from `path`) into
/// `dst`, in place and without recording gradients; the shape must match exactly.
pub fn copy_tensor_into(st: &SafeTensors, name: &str, dst: &mut Tensor, path: &Path) -> Result<()> {
    let view = st
        .tensor(name)
        .map_err(|_| file_err(path, format!("missing tensor {name}")))?;
    let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
    if view.dtype() != Dtype::F32 || shape != dst.size() {
        return Err(file_err(
            path,
            format!(
                "{name}: {:?} {shape:?}, expected F32 {:?}",
                view.dtype(),
                dst.size()
            ),
        ));
    }
    let values: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let src = Tensor::from_slice(&values)
        .reshape(&shape)
        .to_device(dst.device());
    tch::no_grad(|| dst.f_copy_(&src))?;
    Ok(())
}

/// Reads the configuration embedded in a checkpoint.
pub fn read_config(path: &Path) -> Result<PolicyConfig> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        context: "reading checkpoint".into(),
        path: path.to_owned(),
        source,
    })?;
    config_of(&bytes, path)
}

fn config_of(bytes: &[u8], path: &Path) -> Result<PolicyConfig> {
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| file_err(path, e))?;
    let m = meta
        .metadata()
        .as_ref()
        .ok_or_else(|| file_err(path, "no metadata"))?;
    match m.get(FORMAT_KEY) {
        Some(f) if f == FORMAT => {}
        other => {
            return Err(file_err(
                path,
                format!("metadata `{FORMAT_KEY}` is {other:?}, expected {FORMAT}"),
            ));
        }
    }
    let json = m
        .get(CONFIG_KEY)
        .ok_or_else(|| file_err(path, format!("metadata has no `{CONFIG_KEY}`")))?;
    let cfg = PolicyConfig::parse_json(json)
        .map_err(|e| file_err(path, format!("metadata `{CONFIG_KEY}`: {e}")))?;
    cfg.validate().map_err(|e| file_err(path, e))?;
    Ok(cfg)
}

/// Rebuilds the policy stored in `path` (on `device`, or the stored device when None) and
/// copies every parameter in; names and shapes must match exactly. The policy comes back in
/// evaluation mode with N(0, I) priors: knowledge-space priors are state of the knowledge
/// operator, not of the network, and are installed again by the caller.
pub fn load(path: &Path, device: Option<DeviceSpec>) -> Result<StellarPolicy> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        context: "reading checkpoint".into(),
        path: path.to_owned(),
        source,
    })?;
    let mut cfg = config_of(&bytes, path)?;
    if let Some(d) = device {
        cfg.device = d;
    }
    let mut policy = StellarPolicy::new(cfg)?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| file_err(path, e))?;
    let vars = policy.var_store_mut().variables();
    if st.len() != vars.len() {
        return Err(file_err(
            path,
            format!(
                "{} tensors, the configuration builds {}",
                st.len(),
                vars.len()
            ),
        ));
    }
    for (name, mut var) in vars {
        copy_tensor_into(&st, &name, &mut var, path)?;
    }
    // After loading, so moving averages (when saved) are swapped in over the loaded weights.
    policy.set_training(false);
    Ok(policy)
}
