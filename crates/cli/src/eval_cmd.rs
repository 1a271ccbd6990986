//! `hsam eval`: methods and checkpoints on test (or validation) scenarios,
//! and what `hsam reproduce` shares with it: playing one row, the progress
//! bar, row labels and the report files.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use hsam_baselines::Method;
use hsam_eval::{EpisodeMetrics, Split, Summary, report, scenario_seeds};
use hsam_policy::profile::flops;
use indicatif::{ProgressBar, ProgressStyle};

use crate::files::{self, Experiment, peak_rss_mib, write_atomic};

#[derive(Args)]
pub struct EvalArgs {
    /// Experiment file (repeatable); default: the three shipped paper configs.
    #[arg(long = "config", value_name = "FILE")]
    configs: Vec<PathBuf>,
    /// Method (repeatable): rta-orca, rta-astar, greedy-orca, greedy-astar, hungarian-orca; default: all.
    #[arg(long = "method", value_name = "METHOD")]
    methods: Vec<Method>,
    #[command(flatten)]
    scenarios: Scenarios,
    /// Write report.md, results.csv, results.json and episodes.csv here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// A trained run's directory (repeatable): adds its method's row. With
    /// checkpoints and no --method, only they are evaluated; without --config,
    /// on each checkpoint's own config.
    #[arg(long = "checkpoint", value_name = "DIR")]
    checkpoints: Vec<PathBuf>,
    /// Which scenarios: `test` (reported results) or `validation` (for
    /// choosing hyper-parameters; never choose them on test scenarios).
    #[arg(long, value_enum, default_value = "test")]
    split: SplitArg,
    /// Also evaluate each checkpoint with a part removed at inference and
    /// print the change in AS and SS: `hypergraph` (Hyper-SAMARL,
    /// RTA-SAMARL): G* zeroed, the heads read X_ST alone; `identity` (not in
    /// the paper): robot identities relabelled, robot i reading as robot
    /// i + 1 (the last as robot 0), which moves any role a policy keyed to
    /// an identity onto another robot. Repeatable.
    #[arg(long, value_enum)]
    ablate: Vec<Ablation>,
    /// Also evaluate each checkpoint with its velocities from ORCA (not in
    /// the paper): `shield` takes the policy's velocity as ORCA's preferred
    /// velocity; `orca` drives straight to the policy's targets with ORCA,
    /// the local head unused (the learned allocation alone); `head` the
    /// local head alone, without the shield a policy was trained with
    /// (`[train.shield]`); `stop-idle` the local head, robots with no target
    /// left standing still. ORCA's parameters: the config's
    /// `[baselines.orca]`. Repeatable.
    #[arg(long, value_enum)]
    local: Vec<LocalArg>,
    /// Export the checkpoint whose row (as trained) has the highest AS + SS
    /// to DIR, as `hsam export` writes it: the rule by which the shipped
    /// policies are chosen. Only with `--split validation`, two or more
    /// checkpoints and one config.
    #[arg(long, value_name = "DIR")]
    best_to: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// `--split`: which scenarios a command plays.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SplitArg {
    Test,
    Validation,
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Split {
        match s {
            SplitArg::Test => Split::Test,
            SplitArg::Validation => Split::Validation,
        }
    }
}

/// `--ablate`: a part of a trained network removed at inference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Ablation {
    Hypergraph,
    Identity,
}

impl Ablation {
    /// Whether a `method` network has the part: MLP-SAMARL has no hypergraph.
    pub fn applies_to(self, method: hsam_policy::LearnedMethod) -> bool {
        self != Ablation::Hypergraph || method != hsam_policy::LearnedMethod::MlpSamarl
    }
}

impl From<Ablation> for hsam_policy::Ablation {
    fn from(a: Ablation) -> Self {
        match a {
            Ablation::Hypergraph => hsam_policy::Ablation::Hypergraph,
            Ablation::Identity => hsam_policy::Ablation::Identity,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum LocalArg {
    Shield,
    Orca,
    /// The local head's velocities to the env as they are: a policy trained
    /// with `[train.shield]` without its shield.
    Head,
    /// The local head, robots with no target left standing still.
    StopIdle,
}

/// How one checkpoint's row is played: as trained, or changed at inference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Variant {
    AsTrained,
    Ablated(Ablation),
    Local(LocalArg),
}

/// Row-key suffixes of the variants, and what the table label adds.
const VARIANTS: [(Variant, &str, &str); 6] = [
    (Variant::Ablated(Ablation::Hypergraph), " (no G*)", " without G*"),
    (Variant::Ablated(Ablation::Identity), " (relabelled)", " with robot identities relabelled"),
    (Variant::Local(LocalArg::Shield), " (ORCA shield)", " + ORCA shield"),
    (Variant::Local(LocalArg::Orca), " (ORCA local)", ", ORCA local planner"),
    (Variant::Local(LocalArg::Head), " (no shield)", ", local head without a shield"),
    (Variant::Local(LocalArg::StopIdle), " (idle stop)", ", robots without a target standing still"),
];

/// Marks the row key of a policy trained with `[train.shield]`: `hyper-samarl+shield`.
pub const SHIELDED: &str = "+shield";

impl Variant {
    fn suffix(self) -> &'static str {
        VARIANTS.iter().find(|v| v.0 == self).map_or("", |v| v.1)
    }
}

/// Which scenarios, and how many threads play them (`eval` and `reproduce`).
#[derive(Args)]
pub struct Scenarios {
    /// Test episodes per method and config (the paper uses 500).
    #[arg(long, default_value = "500", value_parser = crate::episode_count)]
    pub episodes: usize,
    /// Base seed of the test scenarios (test seeds never overlap training seeds).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores); results do not depend on it.
    #[arg(long, value_parser = crate::thread_count)]
    pub threads: Option<usize>,
}

/// What plays a row: a classical method or a trained network.
pub enum Player<'a> {
    Classical(Method),
    Learned(&'a hsam_train::LoadedPolicy),
}

/// A report's rows: one summary per (row key, config), every episode, and
/// what each row cost.
#[derive(Default)]
pub struct Rows {
    pub summaries: Vec<Summary>,
    pub episodes: Vec<(String, String, EpisodeMetrics)>,
    spent: Vec<Spent>,
}

/// Wall time, simulated robot-steps and matrix-product FLOPs of one row.
struct Spent {
    key: String,
    config: String,
    seconds: f64,
    robot_steps: f64,
    flop: u64,
}

/// The matrix-product FLOPs counted so far on `pool`'s workers
/// ([`flops`], enabled on each when [`pool`] starts it).
fn flop_count(pool: &rayon::ThreadPool) -> u64 {
    pool.broadcast(|_| flops::total()).iter().sum()
}

impl Rows {
    /// Plays `player` on `exp`'s scenarios `seeds` and adds the row `key`.
    pub fn play(
        &mut self,
        key: &str,
        exp: &Experiment,
        player: Player,
        seeds: &[u64],
        pool: &rayon::ThreadPool,
        bar: &ProgressBar,
    ) -> Result<()> {
        bar.set_prefix(format!("{key} {}", exp.sim.name));
        let (start, flop_before) = (Instant::now(), flop_count(pool));
        let eps = match player {
            Player::Classical(m) => pool.install(|| hsam_eval::evaluate(&exp.sim, || m.build(&exp.baselines), seeds, &|| bar.inc(1)))?,
            Player::Learned(p) => hsam_train::evaluate_policy(p, &exp.sim, seeds, pool, &|| bar.inc(1))?,
        };
        let per_second = exp.sim.robots.count as f64 / exp.sim.time_step;
        self.spent.push(Spent {
            key: key.to_string(),
            config: exp.sim.name.clone(),
            seconds: start.elapsed().as_secs_f64(),
            robot_steps: eps.iter().map(|e| (e.time * per_second).round()).sum(),
            flop: flop_count(pool) - flop_before,
        });
        self.summaries.push(Summary::of(key, &exp.sim.name, &eps));
        self.episodes.extend(eps.into_iter().map(|e| (key.to_string(), exp.sim.name.clone(), e)));
        Ok(())
    }

    /// A few lines for stderr: each row's wall time, robot-steps and (learned
    /// rows) matrix products, and how long the learned rows' products alone
    /// would take at a 1024² fp32 GEMM's rate on `pool` (one libtorch thread
    /// per worker, as they play). Not in the report files, so that a rerun's
    /// files stay identical.
    pub fn where_the_time_went(&self, pool: &rayon::ThreadPool) -> String {
        let total: f64 = self.spent.iter().map(|s| s.seconds).sum();
        let per_s = |x: f64, s: f64| x / s.max(f64::MIN_POSITIVE);
        let mut out = String::from("wall time per row (robot-steps simulated; matrix products):\n");
        for s in &self.spent {
            let products = if s.flop > 0 {
                format!(
                    "  {:.1} MFLOP per robot-step, {:.1} GFLOP/s",
                    1e-6 * per_s(s.flop as f64, s.robot_steps),
                    1e-9 * per_s(s.flop as f64, s.seconds)
                )
            } else {
                String::new()
            };
            let _ = writeln!(
                out,
                "  {:<24} {:<9} {:>7.1} s {:>5.1} %  {:>10} robot-steps, {:>8} /s{products}",
                s.key,
                s.config,
                s.seconds,
                100.0 * per_s(s.seconds, total),
                thousands(s.robot_steps as u64),
                thousands(per_s(s.robot_steps, s.seconds).round() as u64),
            );
        }
        let _ = writeln!(out, "  {:<34} {total:>7.1} s", "all");
        let flop: f64 = self.spent.iter().map(|s| s.flop as f64).sum();
        if flop > 0.0 {
            // A learned row ran, so `evaluate_policy` has set libtorch to one thread, as each worker played.
            let workers = pool.current_num_threads();
            let roofline = crate::bench::gemm_rate(tch::Device::Cpu) * workers as f64;
            let learned: f64 = self.spent.iter().filter(|s| s.flop > 0).map(|s| s.seconds).sum();
            let _ = writeln!(
                out,
                "learned rows: {:.1} TFLOP of matrix products in {learned:.1} s ({:.1} GFLOP/s); at a 1024² fp32 GEMM's rate here \
                 ({roofline:.1} GFLOP/s: one libtorch thread on each of {workers} workers) they alone would take {:.1} s",
                1e-12 * flop,
                1e-9 * per_s(flop, learned),
                per_s(1e-9 * flop, roofline)
            );
        }
        out
    }

    /// Writes `report.md` (`md` under a header naming the command), `results.csv`,
    /// `results.json` and `episodes.csv` into `dir`; returns their names.
    pub fn write(&self, dir: &Path, title: &str, md: &str) -> Result<Vec<&'static str>> {
        let header = format!("# {title}\n\nCommand: `{}`\n\n", command_line());
        write_atomic(&dir.join("report.md"), format!("{header}{md}").as_bytes())?;
        write_atomic(&dir.join("results.csv"), report::summary_csv(&self.summaries)?.as_bytes())?;
        write_atomic(&dir.join("results.json"), report::summary_json(&self.summaries)?.as_bytes())?;
        write_atomic(&dir.join("episodes.csv"), report::episodes_csv(&self.episodes)?.as_bytes())?;
        Ok(vec!["report.md", "results.csv", "results.json", "episodes.csv"])
    }
}

/// `hsam SUBCOMMAND ARGS...` as this process was called.
fn command_line() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("hsam {}", args.join(" "))
}

/// A progress bar over `total` episodes (hidden with `quiet`).
pub fn progress_bar(total: u64, quiet: bool) -> Result<ProgressBar> {
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(total) };
    bar.set_style(
        ProgressStyle::with_template("{prefix:>22} [{bar:30}] {pos}/{len} episodes, {per_sec}, eta {eta}")
            .map_err(|e| anyhow::anyhow!("progress bar template: {e}"))?
            .progress_chars("=> "),
    );
    Ok(bar)
}

/// The table label of a row key: a method's paper label (`name@dir` keeps
/// its `@dir`), rows changed at inference (`VARIANTS`) marked.
pub fn row_label(key: &str) -> String {
    let (name, marked) = VARIANTS.iter().find_map(|v| Some((key.strip_suffix(v.1)?, v.2))).unwrap_or((key, ""));
    let base = name.split('@').next().unwrap_or(name);
    let (method, shielded) = base.strip_suffix(SHIELDED).map_or((base, false), |m| (m, true));
    let label = match (name.parse::<Method>(), method.parse::<hsam_policy::LearnedMethod>()) {
        (Ok(m), _) => m.label().to_string(),
        (_, Ok(l)) if shielded => name.replacen(base, &format!("{} (trained with an ORCA shield)", l.label()), 1),
        (_, Ok(l)) => name.replacen(base, l.label(), 1),
        _ => name.to_string(),
    };
    format!("{label}{marked}")
}

/// `1,003,520`.
pub fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, ch) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

/// A worker pool of `threads` threads (all cores when `None`), each
/// counting its matrix-product FLOPs ([`flops`], read by [`Rows`]).
pub fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .start_handler(|_| flops::enable())
        .build()
        .context("cannot start worker threads")
}

/// The index of the checkpoint whose as-trained row (key `keys[i]`) has
/// the highest AS + SS mean; the first of equal ones.
fn best(summaries: &[Summary], keys: &[String]) -> Option<usize> {
    let as_plus_ss = |key: &String| summaries.iter().find(|s| &s.method == key).map(|s| s.allocation_score.mean + s.social_score.mean);
    crate::campaign::highest(keys.iter().map(as_plus_ss))
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let split = Split::from(a.split);
    if let Some(to) = &a.best_to {
        if split != Split::Validation {
            anyhow::bail!(
                "--best-to {}: a checkpoint is chosen on validation scenarios only; add --split validation (never choose on the test split)",
                to.display()
            );
        }
        if a.checkpoints.len() < 2 {
            anyhow::bail!("--best-to {}: expected at least two --checkpoint to choose from, got {}", to.display(), a.checkpoints.len());
        }
    }
    let mut policies = a.checkpoints.iter().map(|dir| files::load_policy(dir)).collect::<Result<Vec<_>>>()?;
    let exps = if a.configs.is_empty() && !policies.is_empty() {
        let mut v: Vec<Experiment> = Vec::new();
        for p in &policies {
            if !v.iter().any(|e| e.sim.name == p.meta.sim.name) {
                v.push(Experiment::of_checkpoint(&p.meta));
            }
        }
        v
    } else {
        Experiment::load_all(&a.configs)?
    };
    if let (Some(to), n @ 2..) = (&a.best_to, exps.len()) {
        anyhow::bail!(
            "--best-to {}: compares checkpoints on one config, got {n} (checkpoints of one config, or one --config)",
            to.display()
        );
    }
    let methods = if a.methods.is_empty() && policies.is_empty() { Method::ALL.to_vec() } else { dedup(a.methods) };
    // Row keys of the learned methods: the method name (+shield when trained
    // with one), or name@dir when repeated.
    let names: Vec<String> = policies
        .iter()
        .map(|p| format!("{}{}", p.meta.state.method.name(), if p.meta.train.shield.is_some() { SHIELDED } else { "" }))
        .collect();
    let learned_keys: Vec<String> = names
        .iter()
        .zip(&a.checkpoints)
        .map(|(name, dir)| if names.iter().filter(|n| *n == name).count() > 1 { format!("{name}@{}", dir.display()) } else { name.clone() })
        .collect();
    let pool = pool(a.scenarios.threads)?;
    let seeds = scenario_seeds(split, a.scenarios.seed, a.scenarios.episodes);
    let variants = |p: &hsam_train::LoadedPolicy| {
        let mut v = vec![Variant::AsTrained];
        for &ablation in &a.ablate {
            if ablation.applies_to(p.meta.state.method) && !v.contains(&Variant::Ablated(ablation)) {
                v.push(Variant::Ablated(ablation));
            }
        }
        for &l in &a.local {
            if !v.contains(&Variant::Local(l)) {
                v.push(Variant::Local(l));
            }
        }
        v
    };
    let learned_passes: usize = policies.iter().map(|p| variants(p).len()).sum();
    let bar = progress_bar((exps.len() * (methods.len() + learned_passes) * a.scenarios.episodes) as u64, a.quiet)?;
    let mut rows = Rows::default();
    for exp in &exps {
        for &m in &methods {
            rows.play(m.name(), exp, Player::Classical(m), &seeds, &pool, &bar)?;
        }
        for (p, key) in policies.iter_mut().zip(&learned_keys) {
            for variant in variants(p) {
                p.net.ablation = match variant {
                    Variant::Ablated(ablation) => Some(ablation.into()),
                    Variant::AsTrained | Variant::Local(_) => None,
                };
                p.local = match variant {
                    Variant::Local(LocalArg::Shield) => hsam_train::Local::Shield(exp.baselines.orca.clone()),
                    Variant::Local(LocalArg::Orca) => hsam_train::Local::Orca(exp.baselines.orca.clone()),
                    Variant::Local(LocalArg::Head) => hsam_train::Local::Policy,
                    Variant::Local(LocalArg::StopIdle) => hsam_train::Local::StopIdle,
                    Variant::AsTrained | Variant::Ablated(_) => p.meta.train.local(),
                };
                rows.play(&format!("{key}{}", variant.suffix()), exp, Player::Learned(&*p), &seeds, &pool, &bar)?;
            }
            p.net.ablation = None;
            p.local = p.meta.train.local();
        }
    }
    let summaries = &rows.summaries;
    let ablation_lines: Vec<String> = summaries
        .iter()
        .filter_map(|changed| {
            let (base, what) = VARIANTS.iter().find_map(|v| Some((changed.method.strip_suffix(v.1)?, v.2)))?;
            let full = summaries.iter().find(|s| s.method == base && s.config == changed.config)?;
            let (as0, as1) = (full.allocation_score.mean, changed.allocation_score.mean);
            let (ss0, ss1) = (full.social_score.mean, changed.social_score.mean);
            let (c0, c1) = (full.collision_rate.mean, changed.collision_rate.mean);
            Some(format!(
                "On {}: {base}{what} changes AS by {:+.1} ({as0:.1} → {as1:.1}), SS by {:+.1} ({ss0:.1} → {ss1:.1}) and the collision rate by {:+.3} ({c0:.3} → {c1:.3}), same {} scenarios.",
                changed.config,
                as1 - as0,
                ss1 - ss0,
                c1 - c0,
                changed.episodes
            ))
        })
        .collect();
    bar.finish_and_clear();
    let mut md = report::markdown(summaries, &row_label);
    if split == Split::Validation {
        md.push_str("\nScenarios: the validation split (for choosing hyper-parameters), not the test split.\n");
    }
    for line in &ablation_lines {
        md.push_str(&format!("\n{line}\n"));
    }
    if let Some(to) = &a.best_to {
        let i = best(summaries, &learned_keys).context("--best-to: no checkpoint row was played")?;
        crate::train_cmd::export_policy(&a.checkpoints[i], to)?;
        md.push_str(&format!(
            "\nHighest AS + SS of the {} checkpoints: {} (row `{}`), exported to {} (`--best-to`).\n",
            a.checkpoints.len(),
            a.checkpoints[i].display(),
            learned_keys[i],
            to.display()
        ));
    }
    println!("{md}");
    if let Some(dir) = &a.out {
        let names = rows.write(dir, "hsam eval", &md)?;
        eprintln!("wrote {}/{{{}}}", dir.display(), names.join(", "));
    }
    eprint!("{}", rows.where_the_time_went(&pool));
    if let Some(mib) = peak_rss_mib() {
        eprintln!("peak memory: {mib:.1} MiB");
    }
    Ok(())
}

fn dedup(mut v: Vec<Method>) -> Vec<Method> {
    let mut seen = Vec::new();
    v.retain(|m| {
        let new = !seen.contains(m);
        seen.push(*m);
        new
    });
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use hsam_eval::{CollisionKinds, Outcome};

    fn row(key: &str, scores: &[(f64, f64)]) -> Summary {
        let eps: Vec<EpisodeMetrics> = scores
            .iter()
            .enumerate()
            .map(|(i, &(allocation_score, social_score))| EpisodeMetrics {
                seed: i as u64,
                outcome: Outcome::Success,
                allocation_score,
                social_score,
                time_efficiency: 1.0,
                discomfort_frequency: 0.0,
                discomfort_severity: 0.0,
                collisions: 0,
                collisions_by_kind: CollisionKinds::default(),
                time: 1.0,
                path_length: 1.0,
                min_human_distance: None,
                team_return: 0.0,
            })
            .collect();
        Summary::of(key, "c", &eps)
    }

    #[test]
    fn the_best_checkpoint_has_the_highest_mean_allocation_plus_social_score() {
        let keys: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
        // b: 90 + 60 = 150 on average; a: 149 (higher AS); c: 150 too, but after b.
        // A variant row of c ("c (no G*)") and a classical row are not candidates.
        let rows = vec![
            row("greedy-orca", &[(100.0, 100.0)]),
            row("a", &[(99.0, 50.0), (99.0, 50.0)]),
            row("b", &[(80.0, 70.0), (100.0, 50.0)]),
            row("c", &[(90.0, 60.0), (90.0, 60.0)]),
            row("c (no G*)", &[(100.0, 100.0)]),
        ];
        assert_eq!(best(&rows, &keys), Some(1));
        assert_eq!(best(&rows[..2], &keys), Some(0));
        assert_eq!(best(&rows[..1], &keys), None);
    }
}
