//! Output of the race-track experiment: per-trial CSV, the summary CSV, the SVG figures (paper
//! Fig. 2 and Fig. 3 a–c) and the printed table.
use super::env::TrialMetrics;
use crate::report::{mean_ci95, LinePlot, MeanCi, Series, PALETTE};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Where IPW and DR take the propensity from (docs/design.md §3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PropensityModel {
    /// Estimated by kernel smoothing on the feature (the paper's choice, the default).
    Feature,
    /// Estimated on state and feature.
    StateFeature,
    /// The logged behaviour propensity, exact.
    Logged,
}

impl PropensityModel {
    /// Every model, in reporting order.
    pub const ALL: [PropensityModel; 3] = [
        PropensityModel::Feature,
        PropensityModel::StateFeature,
        PropensityModel::Logged,
    ];

    /// Short name used in file names and on the command line.
    pub fn key(self) -> &'static str {
        match self {
            PropensityModel::Feature => "feature",
            PropensityModel::StateFeature => "state-feature",
            PropensityModel::Logged => "logged",
        }
    }
}

/// The compared planners (paper Fig. 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// KNN regression moments from the biased log.
    Regression,
    /// IPW moments from the biased log, with its propensity model.
    Ipw(PropensityModel),
    /// Doubly robust moments from the biased log, with its propensity model.
    Dr(PropensityModel),
    /// The planner on the randomised log (the behaviour policy's own model).
    Randomized,
}

impl Method {
    /// The paper's four methods (IPW and DR with the propensity on the feature).
    pub const ALL: [Method; 4] = [
        Method::Regression,
        Method::Ipw(PropensityModel::Feature),
        Method::Dr(PropensityModel::Feature),
        Method::Randomized,
    ];

    /// Every method the given propensity models make, in plotting order.
    pub fn with_models(models: &[PropensityModel]) -> Vec<Method> {
        let mut out = vec![Method::Regression];
        out.extend(models.iter().map(|&m| Method::Ipw(m)));
        out.extend(models.iter().map(|&m| Method::Dr(m)));
        out.push(Method::Randomized);
        out
    }

    /// The propensity model, for IPW and DR.
    pub fn propensity(self) -> Option<PropensityModel> {
        match self {
            Method::Ipw(m) | Method::Dr(m) => Some(m),
            Method::Regression | Method::Randomized => None,
        }
    }

    /// Label used in tables, CSV and legends (the paper's names for the feature propensity).
    pub fn label(self) -> &'static str {
        use PropensityModel::*;
        match self {
            Method::Regression => "Regression",
            Method::Ipw(Feature) => "IPW",
            Method::Ipw(StateFeature) => "IPW (state+feature)",
            Method::Ipw(Logged) => "IPW (logged)",
            Method::Dr(Feature) => "DR",
            Method::Dr(StateFeature) => "DR (state+feature)",
            Method::Dr(Logged) => "DR (logged)",
            Method::Randomized => "Randomized Experiment",
        }
    }
}

/// One evaluation trial's identity and measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialRecord {
    /// The planner.
    pub method: Method,
    /// Veto probability of the safety controller that logged the planner's data (`None` for
    /// the Randomized Experiment, whose log has no safety controller).
    pub p_veto: Option<f64>,
    /// Ice coverage (fraction of cells).
    pub ice: f64,
    /// Environment replicate (terrain, data and plans).
    pub replicate: usize,
    /// Trial within the replicate.
    pub trial: usize,
    /// The trial's RNG seed.
    pub seed: u64,
    /// What was measured.
    pub metrics: TrialMetrics,
}

/// Mean ± 95% CI of each metric for one (p_veto, method, ice level).
///
/// With one terrain per ice level the CI is over trials (rollout noise only). With several it
/// is over the per-terrain means, so it covers terrain, data and plan variability too.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellSummary {
    /// The planner.
    pub method: Method,
    /// Veto probability of its log (`None` for the Randomized Experiment).
    pub p_veto: Option<f64>,
    /// Ice coverage.
    pub ice: f64,
    /// Terrain layouts (replicates) in the cell.
    pub terrains: usize,
    /// Cumulative undiscounted reward.
    pub reward: MeanCi,
    /// Crashes per trial.
    pub crashes: MeanCi,
    /// Aggressive-action frequency.
    pub aggressive: MeanCi,
    /// Mean commanded linear speed.
    pub linear_speed: MeanCi,
    /// Mean commanded |angular speed|.
    pub angular_speed: MeanCi,
    /// Fraction of out-of-support queries.
    pub out_of_support: MeanCi,
}

fn same_p(a: Option<f64>, b: Option<f64>) -> bool {
    match (a, b) {
        (Some(x), Some(y)) => (x - y).abs() < 1e-12,
        (None, None) => true,
        _ => false,
    }
}

/// The (p_veto) groups in reporting order: each logged veto probability, then the Randomized
/// Experiment's `None`.
fn p_groups(records: &[TrialRecord]) -> Vec<Option<f64>> {
    let mut out: Vec<Option<f64>> = Vec::new();
    for r in records {
        if !out.iter().any(|&p| same_p(p, r.p_veto)) {
            out.push(r.p_veto);
        }
    }
    // Largest veto probability first (1.0 is the paper's controller); None last.
    out.sort_by(|a, b| match (a, b) {
        (Some(x), Some(y)) => y.total_cmp(x),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => std::cmp::Ordering::Equal,
    });
    out
}

/// Mean ± CI of `metric` over a cell: over the replicate means when the cell holds more than
/// one replicate, else over its trials.
/// The distinct replicates (terrains) among `records`, ascending.
fn replicates(records: &[&TrialRecord]) -> Vec<usize> {
    let mut reps: Vec<usize> = records.iter().map(|r| r.replicate).collect();
    reps.sort_unstable();
    reps.dedup();
    reps
}

fn cell_ci(cell: &[&TrialRecord], metric: &dyn Fn(&TrialMetrics) -> f64) -> MeanCi {
    let reps = replicates(cell);
    if reps.len() <= 1 {
        return mean_ci95(&cell.iter().map(|r| metric(&r.metrics)).collect::<Vec<_>>());
    }
    let means: Vec<f64> = reps
        .iter()
        .map(|&rep| {
            let v: Vec<f64> = cell
                .iter()
                .filter(|r| r.replicate == rep)
                .map(|r| metric(&r.metrics))
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        })
        .collect();
    mean_ci95(&means)
}

/// Summaries for every (p_veto, method, ice) present in `records`, ordered by p_veto group,
/// then method, then ice.
pub fn summarise(records: &[TrialRecord], ice_levels: &[f64]) -> Vec<CellSummary> {
    let mut methods: Vec<Method> = records.iter().map(|r| r.method).collect();
    methods.sort_unstable();
    methods.dedup();
    let mut out = Vec::new();
    for p in p_groups(records) {
        for &method in &methods {
            for &ice in ice_levels {
                let cell: Vec<&TrialRecord> = records
                    .iter()
                    .filter(|r| {
                        r.method == method && same_p(r.p_veto, p) && (r.ice - ice).abs() < 1e-9
                    })
                    .collect();
                if cell.is_empty() {
                    continue;
                }
                let terrains = replicates(&cell);
                out.push(CellSummary {
                    method,
                    p_veto: p,
                    ice,
                    terrains: terrains.len(),
                    reward: cell_ci(&cell, &|m| m.reward),
                    crashes: cell_ci(&cell, &|m| m.crashes as f64),
                    aggressive: cell_ci(&cell, &|m| m.aggressive_frequency),
                    linear_speed: cell_ci(&cell, &|m| m.mean_linear_speed),
                    angular_speed: cell_ci(&cell, &|m| m.mean_angular_speed),
                    out_of_support: cell_ci(&cell, &|m| m.out_of_support),
                });
            }
        }
    }
    out
}

/// A veto probability as CSV writes it (empty for the randomised log).
pub(crate) fn p_label(p: Option<f64>) -> String {
    p.map_or_else(String::new, |p| format!("{p}"))
}

/// The per-trial CSV.
pub fn trials_csv(records: &[TrialRecord]) -> String {
    let mut s = String::from(
        "method,p_veto,ice,replicate,trial,seed,steps,reward,crashes,aggressive_frequency,\
         mean_linear_speed,mean_angular_speed,out_of_support\n",
    );
    for r in records {
        let m = &r.metrics;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{:.4},{},{:.6},{:.6},{:.6},{:.6}",
            r.method.label(),
            p_label(r.p_veto),
            r.ice,
            r.replicate,
            r.trial,
            r.seed,
            m.steps,
            m.reward,
            m.crashes,
            m.aggressive_frequency,
            m.mean_linear_speed,
            m.mean_angular_speed,
            m.out_of_support
        );
    }
    s
}

/// The summary CSV (mean and CI half-width of every metric).
pub fn summary_csv(cells: &[CellSummary]) -> String {
    let mut s = String::from("method,p_veto,ice,terrains,n");
    for m in [
        "reward",
        "crashes",
        "aggressive",
        "linear_speed",
        "angular_speed",
        "out_of_support",
    ] {
        let _ = write!(s, ",{m}_mean,{m}_ci95");
    }
    s.push('\n');
    for c in cells {
        let _ = write!(
            s,
            "{},{},{},{},{}",
            c.method.label(),
            p_label(c.p_veto),
            c.ice,
            c.terrains,
            c.reward.n
        );
        for v in [
            c.reward,
            c.crashes,
            c.aggressive,
            c.linear_speed,
            c.angular_speed,
            c.out_of_support,
        ] {
            let _ = write!(s, ",{:.6},{:.6}", v.mean, v.half_width);
        }
        s.push('\n');
    }
    s
}

/// One figure: a metric against ice coverage (%), one series per method.
pub fn metric_plot(
    cells: &[&CellSummary],
    methods: &[Method],
    title: &str,
    y_label: &str,
    metric: impl Fn(&CellSummary) -> MeanCi,
) -> LinePlot {
    let series = methods
        .iter()
        .enumerate()
        .filter_map(|(k, &m)| {
            let points: Vec<(f64, f64, f64)> = cells
                .iter()
                .filter(|c| c.method == m)
                .map(|c| {
                    let v = metric(c);
                    (100.0 * c.ice, v.mean, v.half_width)
                })
                .collect();
            (!points.is_empty()).then(|| Series {
                name: m.label().to_string(),
                colour: PALETTE[k % PALETTE.len()].to_string(),
                points,
            })
        })
        .collect();
    LinePlot {
        title: title.to_string(),
        x_label: "ice coverage (%)".to_string(),
        y_label: y_label.to_string(),
        series,
    }
}

/// The figures as (file name, SVG): the paper's Fig. 2 (reward), Fig. 3 a–c and the crash
/// rate, one set per (p_veto, propensity model), each with Regression, that model's IPW and
/// DR, and the Randomized Experiment. With a single (p_veto, model) the names carry no suffix
/// (`reward.svg`, …); otherwise `reward-pveto0.7-logged.svg` and so on.
pub fn figures(cells: &[CellSummary]) -> Vec<(String, String)> {
    let mut models: Vec<PropensityModel> =
        cells.iter().filter_map(|c| c.method.propensity()).collect();
    models.sort_unstable();
    models.dedup();
    let mut ps: Vec<f64> = cells.iter().filter_map(|c| c.p_veto).collect();
    ps.sort_by(|a, b| b.total_cmp(a));
    ps.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
    let single = models.len() <= 1 && ps.len() <= 1;
    let mut out = Vec::new();
    for &p in &ps {
        for &model in &models {
            let methods = [
                Method::Regression,
                Method::Ipw(model),
                Method::Dr(model),
                Method::Randomized,
            ];
            let chosen: Vec<&CellSummary> = cells
                .iter()
                .filter(|c| {
                    c.method == Method::Randomized
                        || (same_p(c.p_veto, Some(p)) && methods.contains(&c.method))
                })
                .collect();
            let suffix = if single {
                String::new()
            } else {
                format!("-pveto{p}-{}", model.key())
            };
            let context = if single {
                String::new()
            } else {
                format!(" — p_veto {p}, propensity on {}", model.key())
            };
            type Metric = fn(&CellSummary) -> MeanCi;
            let specs: [(&str, &str, &str, Metric); 5] = [
                (
                    "reward",
                    "Cumulative reward (mean ± 95% CI)",
                    "cumulative undiscounted reward",
                    |c| c.reward,
                ),
                ("crashes", "Crashes per trial", "crashes", |c| c.crashes),
                (
                    "aggressive",
                    "(a) Aggressive actions (v ≥ 6, |ω| ≥ π/2)",
                    "frequency",
                    |c| c.aggressive,
                ),
                ("linear_speed", "(b) Mean linear speed", "v (m/s)", |c| {
                    c.linear_speed
                }),
                (
                    "angular_speed",
                    "(c) Mean angular speed",
                    "|ω| (rad/s)",
                    |c| c.angular_speed,
                ),
            ];
            for (name, title, y, metric) in specs {
                out.push((
                    format!("{name}{suffix}.svg"),
                    metric_plot(&chosen, &methods, &format!("{title}{context}"), y, metric)
                        .to_svg(),
                ));
            }
        }
    }
    out
}

fn pm(v: MeanCi, digits: usize) -> String {
    if v.half_width.is_finite() {
        format!("{:.*} ± {:.*}", digits, v.mean, digits, v.half_width)
    } else {
        format!("{:.*}", digits, v.mean)
    }
}

/// The printed table: per p_veto, one row per (ice, method); the Randomized Experiment (no
/// safety controller) is repeated in every block.
pub fn table(cells: &[CellSummary], ice_levels: &[f64]) -> String {
    let mut s = String::new();
    let mut ps: Vec<Option<f64>> = cells
        .iter()
        .map(|c| c.p_veto)
        .filter(|p| p.is_some())
        .collect();
    ps.dedup_by(|a, b| same_p(*a, *b));
    if ps.is_empty() {
        ps.push(None);
    }
    let several = ps.len() > 1;
    for p in ps {
        if several {
            let _ = writeln!(s, "\np_veto = {}", p_label(p));
        }
        let _ = writeln!(
            s,
            "{:>5} | {:<22} | {:>20} | {:>13} | {:>15} | {:>13} | {:>13}",
            "ice", "method", "reward", "crashes", "aggressive", "v (m/s)", "|ω| (rad/s)"
        );
        let _ = writeln!(s, "{}", "-".repeat(118));
        for &ice in ice_levels {
            for c in cells.iter().filter(|c| {
                (c.ice - ice).abs() < 1e-9
                    && (same_p(c.p_veto, p) || c.method == Method::Randomized)
            }) {
                let _ = writeln!(
                    s,
                    "{:>4.0}% | {:<22} | {:>20} | {:>13} | {:>15} | {:>13} | {:>13}",
                    100.0 * ice,
                    c.method.label(),
                    pm(c.reward, 0),
                    pm(c.crashes, 1),
                    pm(c.aggressive, 4),
                    pm(c.linear_speed, 2),
                    pm(c.angular_speed, 2)
                );
            }
        }
    }
    s
}

/// How an IPW or DR cell compares with Regression's on reward.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Its 95% CI lies wholly above Regression's.
    Beats,
    /// Its 95% CI lies wholly below Regression's.
    Loses,
    /// The intervals overlap (or one is undefined).
    Overlaps,
}

impl Verdict {
    /// Label for tables and CSV.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Beats => "beats",
            Verdict::Loses => "loses",
            Verdict::Overlaps => "overlaps",
        }
    }

    /// The verdict of `a` against `b` by their CIs.
    pub fn of(a: MeanCi, b: MeanCi) -> Self {
        let (alo, ahi) = (a.mean - a.half_width, a.mean + a.half_width);
        let (blo, bhi) = (b.mean - b.half_width, b.mean + b.half_width);
        if !(a.half_width.is_finite() && b.half_width.is_finite()) {
            Verdict::Overlaps
        } else if alo > bhi {
            Verdict::Beats
        } else if ahi < blo {
            Verdict::Loses
        } else {
            Verdict::Overlaps
        }
    }
}

/// One IPW or DR cell against Regression in the same (p_veto, ice).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    /// IPW or DR with its propensity model.
    pub method: Method,
    /// The log's veto probability.
    pub p_veto: f64,
    /// Ice coverage.
    pub ice: f64,
    /// The method's reward.
    pub reward: MeanCi,
    /// Regression's reward.
    pub regression: MeanCi,
    /// Per-replicate (paired: same terrain, log and trial seeds) reward difference, method −
    /// Regression; over trials when there is one replicate.
    pub paired_difference: MeanCi,
    /// Verdict of the unpaired CIs.
    pub verdict: Verdict,
}

/// Every IPW/DR cell against Regression's, by reward.
pub fn compare(records: &[TrialRecord], cells: &[CellSummary]) -> Vec<Comparison> {
    let mut out = Vec::new();
    for c in cells {
        let (Some(_), Some(p)) = (c.method.propensity(), c.p_veto) else {
            continue;
        };
        let Some(reg) = cells.iter().find(|r| {
            r.method == Method::Regression
                && same_p(r.p_veto, Some(p))
                && (r.ice - c.ice).abs() < 1e-9
        }) else {
            continue;
        };
        let of = |m: Method| -> Vec<&TrialRecord> {
            records
                .iter()
                .filter(|r| {
                    r.method == m && same_p(r.p_veto, Some(p)) && (r.ice - c.ice).abs() < 1e-9
                })
                .collect()
        };
        let (mine, theirs) = (of(c.method), of(Method::Regression));
        let reps = replicates(&mine);
        let diffs: Vec<f64> = if reps.len() > 1 {
            let mean = |v: &[&TrialRecord], rep: usize| {
                let x: Vec<f64> = v
                    .iter()
                    .filter(|r| r.replicate == rep)
                    .map(|r| r.metrics.reward)
                    .collect();
                x.iter().sum::<f64>() / x.len().max(1) as f64
            };
            reps.iter()
                .map(|&rep| mean(&mine, rep) - mean(&theirs, rep))
                .collect()
        } else {
            // Trial k of every method shares its seed: pair by trial.
            mine.iter()
                .filter_map(|m| {
                    theirs
                        .iter()
                        .find(|t| t.replicate == m.replicate && t.trial == m.trial)
                        .map(|t| m.metrics.reward - t.metrics.reward)
                })
                .collect()
        };
        out.push(Comparison {
            method: c.method,
            p_veto: p,
            ice: c.ice,
            reward: c.reward,
            regression: reg.reward,
            paired_difference: mean_ci95(&diffs),
            verdict: Verdict::of(c.reward, reg.reward),
        });
    }
    out
}

/// The comparison CSV.
pub fn comparison_csv(rows: &[Comparison]) -> String {
    let mut s = String::from(
        "method,p_veto,ice,reward_mean,reward_ci95,regression_mean,regression_ci95,\
         paired_difference_mean,paired_difference_ci95,verdict\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{}",
            r.method.label(),
            r.p_veto,
            r.ice,
            r.reward.mean,
            r.reward.half_width,
            r.regression.mean,
            r.regression.half_width,
            r.paired_difference.mean,
            r.paired_difference.half_width,
            r.verdict.label()
        );
    }
    s
}

/// The comparison as a printed table.
pub fn comparison_table(rows: &[Comparison]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>6} | {:>5} | {:<22} | {:>18} | {:>18} | {:>18} | verdict",
        "p_veto", "ice", "method", "reward", "Regression", "paired Δ"
    );
    let _ = writeln!(s, "{}", "-".repeat(112));
    for r in rows {
        let _ = writeln!(
            s,
            "{:>6} | {:>4.0}% | {:<22} | {:>18} | {:>18} | {:>18} | {}",
            r.p_veto,
            100.0 * r.ice,
            r.method.label(),
            pm(r.reward, 0),
            pm(r.regression, 0),
            pm(r.paired_difference, 0),
            r.verdict.label()
        );
    }
    s
}

/// Write `contents` to `dir/name`, returning the path.
pub fn write_file(dir: &Path, name: &str, contents: &str) -> std::io::Result<PathBuf> {
    let p = dir.join(name);
    std::fs::write(&p, contents)?;
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::t_quantile_975;

    fn record(
        method: Method,
        p_veto: Option<f64>,
        replicate: usize,
        trial: usize,
        reward: f64,
    ) -> TrialRecord {
        TrialRecord {
            method,
            p_veto,
            ice: 0.4,
            replicate,
            trial,
            seed: trial as u64,
            metrics: TrialMetrics {
                reward,
                steps: 10,
                ..TrialMetrics::default()
            },
        }
    }

    #[test]
    fn with_several_terrains_the_interval_is_over_terrain_means() {
        // Three terrains, two trials each: terrain means 10, 20, 60.
        let rewards = [[9.0, 11.0], [19.0, 21.0], [50.0, 70.0]];
        let mut records = Vec::new();
        for (rep, pair) in rewards.iter().enumerate() {
            for (trial, &r) in pair.iter().enumerate() {
                records.push(record(Method::Regression, Some(1.0), rep, trial, r));
                // IPW is Regression + 5 on every trial: a paired difference of exactly 5.
                records.push(record(
                    Method::Ipw(PropensityModel::Logged),
                    Some(1.0),
                    rep,
                    trial,
                    r + 5.0,
                ));
            }
        }
        let cells = summarise(&records, &[0.4]);
        assert_eq!(cells.len(), 2);
        let reg = cells[0];
        assert_eq!(
            (reg.method, reg.terrains, reg.reward.n),
            (Method::Regression, 3, 3)
        );
        // Mean 30; sample sd of (10, 20, 60) = √700.
        assert!((reg.reward.mean - 30.0).abs() < 1e-12);
        let hw = t_quantile_975(2) * (700.0f64 / 3.0).sqrt();
        assert!(
            (reg.reward.half_width - hw).abs() < 1e-9,
            "{}",
            reg.reward.half_width
        );
        let cmp = compare(&records, &cells);
        assert_eq!(cmp.len(), 1);
        assert!((cmp[0].paired_difference.mean - 5.0).abs() < 1e-12);
        assert!(cmp[0].paired_difference.half_width.abs() < 1e-9);
        // +5 against an interval of ±66: the unpaired intervals overlap.
        assert_eq!(cmp[0].verdict, Verdict::Overlaps);
    }

    #[test]
    fn verdicts_need_disjoint_intervals() {
        let ci = |mean: f64, half_width: f64| MeanCi {
            mean,
            half_width,
            n: 5,
        };
        assert_eq!(Verdict::of(ci(10.0, 1.0), ci(7.0, 1.0)), Verdict::Beats);
        assert_eq!(Verdict::of(ci(7.0, 1.0), ci(10.0, 1.0)), Verdict::Loses);
        assert_eq!(Verdict::of(ci(9.0, 1.0), ci(7.5, 1.0)), Verdict::Overlaps);
        assert_eq!(
            Verdict::of(ci(90.0, f64::NAN), ci(7.0, 1.0)),
            Verdict::Overlaps
        );
    }
}
