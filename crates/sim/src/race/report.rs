//! Output of the race-track experiment: per-trial CSV, the summary CSV, the SVG figures (paper
//! Fig. 2 and Fig. 3 a–c) and the printed table.
use super::env::TrialMetrics;
use crate::report::{mean_ci95, LinePlot, MeanCi, Series, PALETTE};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The compared planners (paper Fig. 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Method {
    /// KNN regression moments from the biased log.
    Regression,
    /// IPW moments from the biased log.
    Ipw,
    /// Doubly robust moments from the biased log.
    Dr,
    /// The planner on the randomised log (the behaviour policy's own model).
    Randomized,
}

impl Method {
    /// All methods in plotting order.
    pub const ALL: [Method; 4] = [
        Method::Regression,
        Method::Ipw,
        Method::Dr,
        Method::Randomized,
    ];

    /// Label used in tables, CSV and legends.
    pub fn label(self) -> &'static str {
        match self {
            Method::Regression => "Regression",
            Method::Ipw => "IPW",
            Method::Dr => "DR",
            Method::Randomized => "Randomized Experiment",
        }
    }
}

/// One evaluation trial's identity and measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialRecord {
    /// The planner.
    pub method: Method,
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

/// Mean ± 95% CI of each metric for one (method, ice level).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellSummary {
    /// The planner.
    pub method: Method,
    /// Ice coverage.
    pub ice: f64,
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

/// Summaries for every (method, ice) pair present in `records`, ordered by method then ice.
pub fn summarise(records: &[TrialRecord], ice_levels: &[f64]) -> Vec<CellSummary> {
    let mut out = Vec::new();
    for method in Method::ALL {
        for &ice in ice_levels {
            let cell: Vec<&TrialMetrics> = records
                .iter()
                .filter(|r| r.method == method && (r.ice - ice).abs() < 1e-9)
                .map(|r| &r.metrics)
                .collect();
            if cell.is_empty() {
                continue;
            }
            let ci = |f: &dyn Fn(&TrialMetrics) -> f64| {
                mean_ci95(&cell.iter().map(|m| f(m)).collect::<Vec<_>>())
            };
            out.push(CellSummary {
                method,
                ice,
                reward: ci(&|m| m.reward),
                crashes: ci(&|m| m.crashes as f64),
                aggressive: ci(&|m| m.aggressive_frequency),
                linear_speed: ci(&|m| m.mean_linear_speed),
                angular_speed: ci(&|m| m.mean_angular_speed),
                out_of_support: ci(&|m| m.out_of_support),
            });
        }
    }
    out
}

/// The per-trial CSV.
pub fn trials_csv(records: &[TrialRecord]) -> String {
    let mut s = String::from(
        "method,ice,replicate,trial,seed,steps,reward,crashes,aggressive_frequency,\
         mean_linear_speed,mean_angular_speed,out_of_support\n",
    );
    for r in records {
        let m = &r.metrics;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{:.4},{},{:.6},{:.6},{:.6},{:.6}",
            r.method.label(),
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
    let mut s = String::from("method,ice,n");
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
        let _ = write!(s, "{},{},{}", c.method.label(), c.ice, c.reward.n);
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
    cells: &[CellSummary],
    title: &str,
    y_label: &str,
    metric: impl Fn(&CellSummary) -> MeanCi,
) -> LinePlot {
    let series = Method::ALL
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
                colour: PALETTE[k].to_string(),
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

/// The four figures as (file name, SVG).
pub fn figures(cells: &[CellSummary]) -> Vec<(&'static str, String)> {
    vec![
        (
            "reward.svg",
            metric_plot(
                cells,
                "Cumulative reward (mean ± 95% CI)",
                "cumulative undiscounted reward",
                |c| c.reward,
            )
            .to_svg(),
        ),
        (
            "aggressive.svg",
            metric_plot(
                cells,
                "(a) Aggressive actions (v ≥ 6, |ω| ≥ π/2)",
                "frequency",
                |c| c.aggressive,
            )
            .to_svg(),
        ),
        (
            "linear_speed.svg",
            metric_plot(cells, "(b) Mean linear speed", "v (m/s)", |c| {
                c.linear_speed
            })
            .to_svg(),
        ),
        (
            "angular_speed.svg",
            metric_plot(cells, "(c) Mean angular speed", "|ω| (rad/s)", |c| {
                c.angular_speed
            })
            .to_svg(),
        ),
    ]
}

fn pm(v: MeanCi, digits: usize) -> String {
    if v.half_width.is_finite() {
        format!("{:.*} ± {:.*}", digits, v.mean, digits, v.half_width)
    } else {
        format!("{:.*}", digits, v.mean)
    }
}

/// The printed table: one row per (ice, method).
pub fn table(cells: &[CellSummary], ice_levels: &[f64]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>5} | {:<22} | {:>20} | {:>13} | {:>15} | {:>13} | {:>13}",
        "ice", "method", "reward", "crashes", "aggressive", "v (m/s)", "|ω| (rad/s)"
    );
    let _ = writeln!(s, "{}", "-".repeat(118));
    for &ice in ice_levels {
        for c in cells.iter().filter(|c| (c.ice - ice).abs() < 1e-9) {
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
    s
}

/// Write `contents` to `dir/name`, returning the path.
pub fn write_file(dir: &Path, name: &str, contents: &str) -> std::io::Result<PathBuf> {
    let p = dir.join(name);
    std::fs::write(&p, contents)?;
    Ok(p)
}
