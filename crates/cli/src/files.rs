//! Everything that touches the file system: experiment files and atomic
//! writes.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use hsam_baselines::BaselineConfig;
use hsam_policy::PolicyConfig;
use hsam_sim::{Env, SimConfig};
use hsam_train::{CheckpointMeta, LoadedPolicy, TrainConfig};
use serde::{Deserialize, Serialize};

/// The shipped paper configurations, embedded so that the defaults work from
/// any directory (identical to the files under `configs/`).
pub const SHIPPED: &[(&str, &str)] = (&hsam_eval::SHIPPED_CONFIGS as &[(&str, &str)]).split_at(hsam_eval::PAPER_CONFIGS).0;

/// One experiment file: the scenario (`[sim]`), the classical planners'
/// parameters (`[baselines]`), the learned policy's networks (`[policy]`)
/// and training (`[train]`); all but `[sim]` optional.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    pub sim: SimConfig,
    #[serde(default)]
    pub baselines: BaselineConfig,
    #[serde(default)]
    pub policy: PolicyConfig,
    #[serde(default)]
    pub train: TrainConfig,
}

impl Experiment {
    /// Parses and validates `text` read from `origin`; every error names the
    /// file and the field. Also generates one scenario, so that infeasible
    /// placements are reported here rather than mid-evaluation.
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let exp: Experiment = toml::from_str(text).map_err(|e| anyhow::anyhow!("{origin}: {}", e.to_string().trim_end()))?;
        exp.sim.validate().map_err(|e| anyhow::anyhow!("{origin}: sim.{e}"))?;
        exp.policy.validate().map_err(|e| anyhow::anyhow!("{origin}: policy.{e}"))?;
        exp.train.validate().map_err(|e| anyhow::anyhow!("{origin}: train.{e}"))?;
        exp.train.rollout_sim(&exp.sim).map_err(|e| anyhow::anyhow!("{origin}: train.{e}"))?;
        if let Err((field, expected, got)) = exp.baselines.orca.check() {
            bail!("{origin}: baselines.orca.{field}: expected {expected}, got {got}");
        }
        Env::new(exp.sim.clone(), 0).map_err(|e| anyhow::anyhow!("{origin}: {e}"))?;
        Ok(exp)
    }

    /// The experiment a checkpoint was trained on (classical planners at their defaults).
    pub fn of_checkpoint(meta: &CheckpointMeta) -> Self {
        Self { sim: meta.sim.clone(), baselines: BaselineConfig::default(), policy: meta.policy.clone(), train: meta.train.clone() }
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config file {}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The given files, or the three shipped paper configurations.
    pub fn load_all(paths: &[PathBuf]) -> Result<Vec<Self>> {
        if paths.is_empty() {
            SHIPPED.iter().map(|(name, text)| Self::parse(text, name)).collect()
        } else {
            let exps = paths.iter().map(|p| Self::load(p)).collect::<Result<Vec<_>>>()?;
            for (i, a) in exps.iter().enumerate() {
                if let Some(b) = exps[..i].iter().find(|b| b.sim.name == a.sim.name) {
                    bail!("{}: config name {:?} is used twice (names key the report rows)", paths[i].display(), b.sim.name);
                }
            }
            Ok(exps)
        }
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same
/// directory, then a rename, so no half-written file is ever left.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))?;
    let name = path.file_name().with_context(|| format!("{} is not a file path", path.display()))?;
    let tmp = dir.join(format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id()));
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// Peak resident memory of this process (MiB), from /proc on Linux.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// `DIR/checkpoint.safetensors` and `DIR/checkpoint.json`.
pub fn checkpoint_paths(dir: &Path) -> (PathBuf, PathBuf) {
    (dir.join("checkpoint.safetensors"), dir.join("checkpoint.json"))
}

/// SHA-256 of `bytes` as lowercase hex.
fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes a checkpoint: the tensors through a temporary file and a rename,
/// then the metadata (also renamed into place) with the tensors' SHA-256,
/// which [`read_checkpoint`] checks: a kill between the two renames leaves
/// a pair that is refused, never one that loads wrongly.
pub fn write_checkpoint(dir: &Path, meta: &CheckpointMeta, tensors: &[(String, tch::Tensor)]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))?;
    let (weights, json) = checkpoint_paths(dir);
    let tmp = dir.join(format!(".checkpoint.{}.tmp.safetensors", std::process::id()));
    tch::Tensor::write_safetensors(tensors, &tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    let bytes = std::fs::read(&tmp).with_context(|| format!("cannot read back {}", tmp.display()))?;
    let meta = CheckpointMeta { weights_sha256: Some(sha256_hex(&bytes)), ..meta.clone() };
    std::fs::rename(&tmp, &weights).with_context(|| format!("cannot move {} to {}", tmp.display(), weights.display()))?;
    write_atomic(&json, serde_json::to_string_pretty(&meta)?.as_bytes())
}

/// Reads a checkpoint's metadata (`DIR/checkpoint.json`); errors name the file.
pub fn read_checkpoint_meta(dir: &Path) -> Result<CheckpointMeta> {
    let (_, json) = checkpoint_paths(dir);
    let text = std::fs::read_to_string(&json).with_context(|| format!("cannot read checkpoint metadata {}", json.display()))?;
    serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: not valid checkpoint metadata: {e}", json.display()))
}

/// Reads a checkpoint; errors name the file and what is wrong with it,
/// including tensors that are not the ones the metadata was saved with.
pub fn read_checkpoint(dir: &Path) -> Result<(CheckpointMeta, Vec<(String, tch::Tensor)>)> {
    let meta = read_checkpoint_meta(dir)?;
    let (weights, json) = checkpoint_paths(dir);
    let bytes = std::fs::read(&weights).with_context(|| format!("cannot read checkpoint tensors {}", weights.display()))?;
    if let Some(expected) = &meta.weights_sha256 {
        let got = sha256_hex(&bytes);
        if &got != expected {
            bail!(
                "{}: SHA-256 {got} is not the {expected} that {} was saved with (a save interrupted between the two files?); \
                 restore both files from one save",
                weights.display(),
                json.display()
            );
        }
    }
    let tensors = tch::Tensor::read_safetensors(&weights)
        .map_err(|e| anyhow::anyhow!("{}: not a readable safetensors file: {e}", weights.display()))?;
    Ok((meta, tensors))
}

/// `DIR/train.lock`, holding the pid of the `hsam train` that writes DIR.
/// A second `hsam train` into DIR is refused while that process lives; a
/// lock left by a process that died (a kill) is taken over, and the
/// temporary files such a process may have left are removed. The lock goes
/// when the holder drops it.
pub struct RunLock {
    path: PathBuf,
}

impl RunLock {
    pub fn acquire(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))?;
        let path = dir.join("train.lock");
        for _ in 0..2 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    use std::io::Write;
                    write!(f, "{}", std::process::id()).with_context(|| format!("cannot write {}", path.display()))?;
                    remove_stale_temporaries(dir)?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    if let Some(pid) = lock_holder(dir) {
                        bail!(
                            "{}: run directory in use by another hsam train (pid {pid}); wait for it to finish or stop it",
                            dir.display()
                        );
                    }
                    // Left by a process that is gone: take it over.
                    std::fs::remove_file(&path).with_context(|| format!("cannot remove the stale lock {}", path.display()))?;
                }
                Err(e) => return Err(e).with_context(|| format!("cannot create {}", path.display())),
            }
        }
        bail!("{}: could not take the run directory's lock", path.display())
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Best effort: a lock that cannot be removed is taken over later (its pid is gone).
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The pid of a live `hsam train` holding `dir`'s lock, if any.
pub fn lock_holder(dir: &Path) -> Option<i32> {
    let text = std::fs::read_to_string(dir.join("train.lock")).ok()?;
    text.trim().parse::<i32>().ok().filter(|&pid| process_alive(pid))
}

/// Whether a process with this pid exists (signal 0 checks without sending).
fn process_alive(pid: i32) -> bool {
    // SAFETY: kill with signal 0 only checks for the process; it has no other effect.
    pid > 0 && (unsafe { libc::kill(pid, 0) } == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM))
}

/// Removes the temporary files of interrupted atomic writes (`.NAME.PID.tmp`,
/// `.checkpoint.PID.tmp.safetensors`) from a run directory whose lock this
/// process holds.
fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let path = entry.with_context(|| format!("cannot list {}", dir.display()))?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if name.starts_with('.') && (name.ends_with(".tmp") || name.ends_with(".tmp.safetensors")) && path.is_file() {
            std::fs::remove_file(&path).with_context(|| format!("cannot remove the stale temporary file {}", path.display()))?;
        }
    }
    Ok(())
}

/// A trained policy from a run directory, for inference on the CPU.
pub fn load_policy(dir: &Path) -> Result<LoadedPolicy> {
    let (meta, tensors) = read_checkpoint(dir)?;
    LoadedPolicy::new(meta, &tensors, tch::Device::Cpu).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))
}
