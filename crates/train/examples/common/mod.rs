//! What the examples share: `RUN_DIR [EPISODES]` from the command line and
//! the run directory's policy.

use std::error::Error;

use hsam_train::{CheckpointMeta, LoadedPolicy};
use tch::{Device, Tensor};

/// The run (or exported) directory and the episode count (`episodes` if not
/// given); `usage` is the example's usage line for a missing directory.
pub fn args(usage: &str, episodes: usize) -> Result<(String, usize), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let dir = args.next().ok_or_else(|| format!("usage: {usage}"))?;
    let episodes = args.next().map_or(Ok(episodes), |s| s.parse())?;
    Ok((dir, episodes))
}

/// The policy in `dir` (checkpoint.json and checkpoint.safetensors), on the CPU.
pub fn load(dir: &str) -> Result<LoadedPolicy, Box<dyn Error>> {
    let meta: CheckpointMeta = serde_json::from_str(&std::fs::read_to_string(format!("{dir}/checkpoint.json"))?)?;
    let tensors = Tensor::read_safetensors(format!("{dir}/checkpoint.safetensors"))?;
    Ok(LoadedPolicy::new(meta, &tensors, Device::Cpu)?)
}
