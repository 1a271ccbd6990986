//! The paper's Table I (Hyper-SAMARL §V, "Simulation Experiment Results"),
//! as printed there: integers, no confidence intervals, 500 test episodes
//! per cell by the paper's account.

/// The paper's configurations, in its column order (the names of the first
/// [`crate::PAPER_CONFIGS`] shipped configs).
pub const CONFIGS: [&str; 3] = ["3r5h10p", "5r5h10p", "5r10h20p"];

/// One method's row: the method's name as `hsam` spells it, then the
/// average allocation score and average social score per config of [`CONFIGS`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperRow {
    pub method: &'static str,
    pub allocation_score: [f64; 3],
    pub social_score: [f64; 3],
}

use crate::report::Score;

/// Table I of the paper, in its row order.
pub const TABLE_I: [PaperRow; 5] = [
    PaperRow { method: "rta-astar", allocation_score: [7.0, 14.0, 15.0], social_score: [12.0, 11.0, 8.0] },
    PaperRow { method: "rta-orca", allocation_score: [35.0, 40.0, 37.0], social_score: [23.0, 20.0, 15.0] },
    PaperRow { method: "rta-samarl", allocation_score: [27.0, 32.0, 23.0], social_score: [82.0, 75.0, 70.0] },
    PaperRow { method: "mlp-samarl", allocation_score: [62.0, 67.0, 59.0], social_score: [54.0, 49.0, 41.0] },
    PaperRow { method: "hyper-samarl", allocation_score: [93.0, 95.0, 91.0], social_score: [91.0, 87.0, 82.0] },
];

/// The paper's `score` for `method` on `config`, if it reports one.
pub fn value(method: &str, config: &str, score: Score) -> Option<f64> {
    let c = CONFIGS.iter().position(|&n| n == config)?;
    let row = TABLE_I.iter().find(|r| r.method == method)?;
    Some(match score {
        Score::Allocation => row.allocation_score[c],
        Score::Social => row.social_score[c],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_configs_are_the_first_shipped_ones() {
        for (name, (path, text)) in CONFIGS.iter().zip(&crate::SHIPPED_CONFIGS[..crate::PAPER_CONFIGS]) {
            assert!(path.ends_with(&format!("{name}.toml")), "{path}");
            assert!(text.contains(&format!("name = \"{name}\"")), "{path}");
        }
    }

    #[test]
    fn values_are_looked_up_by_method_and_config() {
        assert_eq!(value("hyper-samarl", "5r10h20p", Score::Allocation), Some(91.0));
        assert_eq!(value("hyper-samarl", "5r10h20p", Score::Social), Some(82.0));
        assert_eq!(value("rta-astar", "3r5h10p", Score::Social), Some(12.0));
        assert_eq!(value("greedy-orca", "3r5h10p", Score::Allocation), None);
        assert_eq!(value("rta-orca", "tiny", Score::Allocation), None);
    }
}
