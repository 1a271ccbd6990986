//! Reports: the paper's Table I layout in Markdown, every aggregate as CSV
//! and JSON, and per-episode CSV. All as strings; writing files is the CLI's.

use std::fmt::Write as _;

use crate::metrics::{EpisodeMetrics, Stat, Summary};

/// `mean ± ci95` with `digits` decimals; `–` for an undefined mean.
pub fn cell(s: &Stat, digits: usize) -> String {
    if s.mean.is_nan() { "–".to_string() } else { format!("{:.*} ± {:.*}", digits, s.mean, digits, s.ci95) }
}

/// Ordered unique values, in first-seen order.
pub fn unique<'a>(items: impl Iterator<Item = &'a str>) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for i in items {
        if !out.contains(&i) {
            out.push(i);
        }
    }
    out
}

/// Markdown report: Table I (methods × configs, AS and SS with 95 % CIs),
/// then one detail table per config with every aggregate.
pub fn markdown(summaries: &[Summary], labels: &dyn Fn(&str) -> String) -> String {
    format!("{}{}", table(summaries, labels), details(summaries, labels))
}

/// The episode count of each config, as `3r5h10p: 500, ...`.
pub fn episode_counts(summaries: &[Summary]) -> String {
    unique(summaries.iter().map(|s| s.config.as_str()))
        .iter()
        .filter_map(|c| summaries.iter().find(|s| s.config == *c).map(|s| format!("{c}: {}", s.episodes)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The two scores of Table I.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Score {
    Allocation,
    Social,
}

impl Score {
    pub const ALL: [Score; 2] = [Score::Allocation, Score::Social];

    /// `AS` / `SS`.
    pub fn short(self) -> &'static str {
        match self {
            Score::Allocation => "AS",
            Score::Social => "SS",
        }
    }

    /// `Allocation score (AS)` / `Social score (SS)`.
    pub fn title(self) -> &'static str {
        match self {
            Score::Allocation => "Allocation score (AS)",
            Score::Social => "Social score (SS)",
        }
    }

    pub fn stat(self, s: &Summary) -> Stat {
        match self {
            Score::Allocation => s.allocation_score,
            Score::Social => s.social_score,
        }
    }
}

/// The Table I layout: a header, then one row per method with its label,
/// the AS cells of every config, then the SS cells; `cell(method, config, score)`.
pub fn grid(
    title: &str,
    methods: &[&str],
    configs: &[&str],
    label: &dyn Fn(&str) -> String,
    cell: &dyn Fn(&str, &str, Score) -> String,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "## {title}\n");
    let _ = write!(out, "| Method |");
    for score in Score::ALL {
        for c in configs {
            let _ = write!(out, " {} {c} |", score.short());
        }
    }
    let _ = writeln!(out);
    let _ = writeln!(out, "|---|{}", "---|".repeat(Score::ALL.len() * configs.len()));
    for m in methods {
        let _ = write!(out, "| {} |", label(m));
        for score in Score::ALL {
            for c in configs {
                let _ = write!(out, " {} |", cell(m, c, score));
            }
        }
        let _ = writeln!(out);
    }
    out
}

/// Table I alone: methods × configs, AS and SS with 95 % CIs.
pub fn table(summaries: &[Summary], labels: &dyn Fn(&str) -> String) -> String {
    let methods = unique(summaries.iter().map(|s| s.method.as_str()));
    let configs = unique(summaries.iter().map(|s| s.config.as_str()));
    let find = |m: &str, c: &str| summaries.iter().find(|s| s.method == m && s.config == c);
    let value = |m: &str, c: &str, score: Score| find(m, c).map_or_else(|| "–".to_string(), |s| cell(&score.stat(s), 1));
    let title = "Table I: average allocation score (AS) and social score (SS), mean ± 95 % CI";
    format!("{}\nEpisodes per method and config: {}.\n", grid(title, &methods, &configs, labels, &value), episode_counts(summaries))
}

/// One table per config with every aggregate of every method.
pub fn details(summaries: &[Summary], labels: &dyn Fn(&str) -> String) -> String {
    let methods = unique(summaries.iter().map(|s| s.method.as_str()));
    let configs = unique(summaries.iter().map(|s| s.config.as_str()));
    let find = |m: &str, c: &str| summaries.iter().find(|s| s.method == m && s.config == c);
    let mut out = String::new();
    for c in &configs {
        let _ = writeln!(out, "\n### {c}: all metrics\n");
        let _ = writeln!(
            out,
            "| Method | AS | SS | TE | DF | DS | success | collision | coll. ped. | coll. robot | coll. obst. | timeout | time (s) | path (m) | min dist (m) | return |"
        );
        let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for m in &methods {
            if let Some(s) = find(m, c) {
                let st = s.stats();
                let _ = write!(out, "| {} |", labels(m));
                for (i, (_, v)) in st.iter().enumerate() {
                    let digits = if (2..=10).contains(&i) || i == 13 { 3 } else { 1 };
                    let _ = write!(out, " {} |", cell(v, digits));
                }
                let _ = writeln!(out);
            }
        }
    }
    out
}

/// One CSV row per method × config: every aggregate as `<name>` and
/// `<name>_ci95`.
pub fn summary_csv(summaries: &[Summary]) -> Result<String, csv::Error> {
    let mut w = csv::Writer::from_writer(Vec::new());
    if let Some(first) = summaries.first() {
        let mut header = vec!["method".to_string(), "config".to_string(), "episodes".to_string()];
        for (name, _) in first.stats() {
            header.push(name.to_string());
            header.push(format!("{name}_ci95"));
        }
        w.write_record(&header)?;
    }
    for s in summaries {
        let mut row = vec![s.method.clone(), s.config.clone(), s.episodes.to_string()];
        for (_, v) in s.stats() {
            row.push(v.mean.to_string());
            row.push(v.ci95.to_string());
        }
        w.write_record(&row)?;
    }
    let bytes = w.into_inner().map_err(|e| e.into_error())?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

/// One CSV row per episode.
pub fn episodes_csv(rows: &[(String, String, EpisodeMetrics)]) -> Result<String, csv::Error> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "method",
        "config",
        "seed",
        "outcome",
        "allocation_score",
        "social_score",
        "time_efficiency",
        "discomfort_frequency",
        "discomfort_severity",
        "collisions",
        "collisions_human",
        "collisions_robot",
        "collisions_obstacle",
        "time",
        "path_length",
        "min_human_distance",
        "team_return",
    ])?;
    for (m, c, e) in rows {
        w.write_record([
            m.clone(),
            c.clone(),
            e.seed.to_string(),
            format!("{:?}", e.outcome).to_lowercase(),
            e.allocation_score.to_string(),
            e.social_score.to_string(),
            e.time_efficiency.to_string(),
            e.discomfort_frequency.to_string(),
            e.discomfort_severity.to_string(),
            e.collisions.to_string(),
            e.collisions_by_kind.human.to_string(),
            e.collisions_by_kind.robot.to_string(),
            e.collisions_by_kind.obstacle.to_string(),
            e.time.to_string(),
            e.path_length.to_string(),
            e.min_human_distance.map_or_else(String::new, |d| d.to_string()),
            e.team_return.to_string(),
        ])?;
    }
    let bytes = w.into_inner().map_err(|e| e.into_error())?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

/// JSON array of summaries (every aggregate as `{mean, ci95, n}`).
pub fn summary_json(summaries: &[Summary]) -> Result<String, serde_json::Error> {
    serde_json::to_string_pretty(summaries)
}
