//! Named tensors read back from a safetensors file (optimiser states, condition banks,
//! replay and EWC state), with errors that name the file and what it should hold.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use tch::Tensor;

/// The tensors of one safetensors file.
pub struct TensorFile {
    path: PathBuf,
    what: String,
    tensors: Vec<(String, Tensor)>,
}

impl TensorFile {
    /// Reads `path`, which should hold `what` (for error messages, e.g. "condition bank").
    pub fn read(path: &Path, what: &str) -> Result<TensorFile> {
        let tensors = Tensor::read_safetensors(path)
            .with_context(|| format!("{}: not a readable {what}", path.display()))?;
        Ok(TensorFile {
            path: path.to_path_buf(),
            what: what.to_string(),
            tensors,
        })
    }

    /// The tensor called `name`; an error naming the file when it is absent.
    pub fn get(&self, name: &str) -> Result<Tensor> {
        self.tensors
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| t.shallow_clone())
            .with_context(|| format!("{}: {} lacks '{name}'", self.path.display(), self.what))
    }

    /// Every (name, tensor) of the file.
    pub fn into_tensors(self) -> Vec<(String, Tensor)> {
        self.tensors
    }
}
