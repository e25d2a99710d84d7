//! Network weights as safetensors files (the format PyTorch and the field
//! use): load into and save from a network's [`Registry`] on a tape, and
//! plain tensor maps for fixtures and outputs.
//!
//! Loading is strict: every registered tensor must be present as F32 with
//! its registered shape and finite values, and the file may hold nothing
//! else (PyTorch's unused `*.num_batches_tracked` excepted). Every error
//! names the file and the tensor.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use ovo_core::nn::registry::Registry;
use ovo_core::tape::{Tape, TensorId};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

/// One tensor read from a file: its shape and values.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor<T> {
    pub shape: Vec<usize>,
    pub data: Vec<T>,
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read weights file {}", path.display()))
}

fn parse<'a>(path: &Path, bytes: &'a [u8]) -> Result<SafeTensors<'a>> {
    SafeTensors::deserialize(bytes).map_err(|e| anyhow!("{}: not a valid safetensors file: {e}", path.display()))
}

fn f32_values(path: &Path, name: &str, view: &TensorView<'_>) -> Result<Vec<f32>> {
    if view.dtype() != Dtype::F32 {
        bail!("{}: tensor `{name}` has dtype {:?}, expected F32", path.display(), view.dtype());
    }
    let v: Vec<f32> = view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        bail!("{}: tensor `{name}` has a non-finite value {} at element {i}", path.display(), v[i]);
    }
    Ok(v)
}

/// Every tensor of a file as f64 (F32 and F64 are accepted; values must be
/// finite). For fixtures whose references are float64.
pub fn read_f64(path: &Path) -> Result<BTreeMap<String, Tensor<f64>>> {
    let bytes = read_file(path)?;
    let st = parse(path, &bytes)?;
    let mut out = BTreeMap::new();
    for (name, view) in st.iter() {
        let data: Vec<f64> = match view.dtype() {
            Dtype::F32 => f32_values(path, name, &view)?.into_iter().map(f64::from).collect(),
            Dtype::F64 => view.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8]))).collect(),
            d => bail!("{}: tensor `{name}` has dtype {d:?}, expected F32 or F64", path.display()),
        };
        if let Some(i) = data.iter().position(|x| !x.is_finite()) {
            bail!("{}: tensor `{name}` has a non-finite value at element {i}", path.display());
        }
        out.insert(name.to_string(), Tensor { shape: view.shape().to_vec(), data });
    }
    Ok(out)
}

/// Every tensor of a file as f32 (F32 only, finite).
pub fn read_f32(path: &Path) -> Result<BTreeMap<String, Tensor<f32>>> {
    let bytes = read_file(path)?;
    let st = parse(path, &bytes)?;
    let mut out = BTreeMap::new();
    for (name, view) in st.iter() {
        let data = f32_values(path, name, &view)?;
        out.insert(name.to_string(), Tensor { shape: view.shape().to_vec(), data });
    }
    Ok(out)
}

/// The file's `__metadata__` (empty when it has none).
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let bytes = read_file(path)?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| anyhow!("{}: not a valid safetensors file: {e}", path.display()))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// Writes F32 tensors (name, shape, values) with optional metadata.
pub fn write_f32(path: &Path, tensors: &[(&str, &[usize], &[f32])], metadata: &[(&str, &str)]) -> Result<()> {
    let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(tensors.len());
    for &(name, shape, data) in tensors {
        if shape.iter().product::<usize>() != data.len() {
            bail!("{}: tensor `{name}` has {} values for shape {shape:?}", path.display(), data.len());
        }
        if let Some(i) = data.iter().position(|x| !x.is_finite()) {
            bail!("{}: refusing to write tensor `{name}`: non-finite value at element {i}", path.display());
        }
        bufs.push((name.to_string(), shape.to_vec(), data.iter().flat_map(|v| v.to_le_bytes()).collect()));
    }
    let blob = serialize_f32(&bufs, metadata).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    // What was written must read back as the same tensors (the format is
    // assembled here, so it is checked by the crate's own parser).
    let st = SafeTensors::deserialize(&blob).map_err(|e| anyhow!("{}: cannot serialise: {e}", path.display()))?;
    for (name, shape, bytes) in &bufs {
        let v = st.tensor(name).map_err(|e| anyhow!("{}: cannot serialise tensor `{name}`: {e}", path.display()))?;
        if v.shape() != shape.as_slice() || v.data() != bytes.as_slice() {
            bail!("{}: cannot serialise tensor `{name}`: read-back differs", path.display());
        }
    }
    std::fs::write(path, blob).with_context(|| format!("cannot write weights file {}", path.display()))
}

/// The safetensors bytes of F32 tensors in the given order, with the
/// metadata keys sorted: the same tensors always give the same file bytes
/// (the crate's `serialize` writes metadata in `HashMap` order, so two runs
/// of the same training produced files that differed in the header).
/// Layout: u64 little-endian header length, the JSON header padded with
/// spaces to a multiple of 8 bytes, then the tensors back to back.
fn serialize_f32(tensors: &[(String, Vec<usize>, Vec<u8>)], metadata: &[(&str, &str)]) -> Result<Vec<u8>> {
    let mut seen = std::collections::BTreeSet::new();
    for (name, _, _) in tensors {
        if name == "__metadata__" || !seen.insert(name.as_str()) {
            bail!("duplicate or reserved tensor name `{name}`");
        }
    }
    let mut header = String::from("{");
    if !metadata.is_empty() {
        let sorted: BTreeMap<&str, &str> = metadata.iter().copied().collect();
        if sorted.len() != metadata.len() {
            bail!("duplicate metadata key");
        }
        header.push_str("\"__metadata__\":");
        header.push_str(&serde_json::to_string(&sorted)?);
    }
    let mut offset = 0usize;
    for (name, shape, bytes) in tensors {
        if header.len() > 1 {
            header.push(',');
        }
        let end = offset + bytes.len();
        header.push_str(&format!(
            "{}:{{\"dtype\":\"F32\",\"shape\":{},\"data_offsets\":[{offset},{end}]}}",
            serde_json::to_string(name)?,
            serde_json::to_string(shape)?
        ));
        offset = end;
    }
    header.push('}');
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let mut blob = Vec::with_capacity(8 + header.len() + offset);
    blob.extend_from_slice(&(header.len() as u64).to_le_bytes());
    blob.extend_from_slice(header.as_bytes());
    for (_, _, bytes) in tensors {
        blob.extend_from_slice(bytes);
    }
    Ok(blob)
}

/// Loads every tensor of `registry` from `path` into `tape` (strict; see
/// the module doc). Nothing is written to the tape unless the whole file checks out.
pub fn load<const N: usize>(path: &Path, registry: &Registry<TensorId>, tape: &mut Tape<'_, N>) -> Result<()> {
    let bytes = read_file(path)?;
    let st = parse(path, &bytes)?;
    let mut values = Vec::with_capacity(registry.entries().len());
    for e in registry.entries() {
        let name = e.name.as_str();
        let view = st.tensor(name).map_err(|_| anyhow!("{}: tensor `{name}` is missing (expected shape {:?})", path.display(), e.shape.dims()))?;
        if view.shape() != e.shape.dims() {
            bail!("{}: tensor `{name}` has shape {:?}, expected {:?}", path.display(), view.shape(), e.shape.dims());
        }
        values.push(f32_values(path, name, &view)?);
    }
    for name in st.names() {
        if registry.find(name).is_none() && !name.ends_with("num_batches_tracked") {
            bail!("{}: unexpected tensor `{name}` (not a tensor of this network)", path.display());
        }
    }
    for (e, v) in registry.entries().iter().zip(values) {
        let dst = tape.value_mut(e.id).map_err(|err| anyhow!("tensor `{}`: {err:?}", e.name))?;
        dst.copy_from_slice(&v);
    }
    Ok(())
}

/// Saves every tensor of `registry` from `tape` to `path` (F32, canonical
/// names; safetensors sorts the entries by name).
pub fn save<const N: usize>(path: &Path, registry: &Registry<TensorId>, tape: &Tape<'_, N>, metadata: &[(&str, &str)]) -> Result<()> {
    let mut list = Vec::with_capacity(registry.entries().len());
    for e in registry.entries() {
        let v = tape.value(e.id).map_err(|err| anyhow!("tensor `{}`: {err:?}", e.name))?;
        list.push((e.name.as_str(), e.shape.dims(), v));
    }
    write_f32(path, &list, metadata)
}
