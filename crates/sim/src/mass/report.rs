//! Output of the `mass` experiment: per-trial CSV, the table in the paper's layout with 95% CIs,
//! and an SVG bar chart.
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io;
use std::path::Path;

/// The eight compared methods, in the paper's column order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Method {
    /// Regression (k-NN) moments, plain planner.
    Regression,
    /// IPW moments, plain planner.
    Ipw,
    /// DR moments, plain planner.
    Dr,
    /// Regression moments with MOReL pessimism (the paper's "MOReL").
    Morel,
    /// IPW moments with MOReL pessimism.
    IpwMorel,
    /// DR moments with MOReL pessimism.
    DrMorel,
    /// Offline fitted Q iteration.
    QLearning,
    /// Behaviour cloning.
    Imitation,
}

impl Method {
    /// All eight, in column order.
    pub const ALL: [Method; 8] = [
        Method::Regression,
        Method::Ipw,
        Method::Dr,
        Method::Morel,
        Method::IpwMorel,
        Method::DrMorel,
        Method::QLearning,
        Method::Imitation,
    ];

    /// The paper's column header.
    pub fn label(self) -> &'static str {
        match self {
            Method::Regression => "Regression",
            Method::Ipw => "IPW",
            Method::Dr => "DR",
            Method::Morel => "MOReL",
            Method::IpwMorel => "IPW-MOReL",
            Method::DrMorel => "DR-MOReL",
            Method::QLearning => "Q-learning",
            Method::Imitation => "IL",
        }
    }
}

/// The paper's Table I, rows 15/20/25/30 kg, columns in `Method::ALL` order.
pub const PAPER_TABLE: [(f64, [f64; 8]); 4] = [
    (15.0, [0.64, 0.72, 0.75, 0.71, 0.81, 0.82, 0.24, 0.33]),
    (20.0, [0.72, 0.73, 0.84, 0.85, 0.86, 0.92, 0.33, 0.39]),
    (25.0, [0.75, 0.78, 0.81, 0.79, 0.87, 0.91, 0.38, 0.41]),
    (30.0, [0.71, 0.83, 0.89, 0.88, 0.95, 0.97, 0.51, 0.52]),
];

/// One evaluation episode of one policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// Which logged dataset the policy learned from.
    pub replicate: usize,
    /// Trial number within the cell.
    pub trial: usize,
    /// Chassis mass, kg.
    pub mass: f64,
    /// Method label, or `random` / `ground_truth` for the normalisers.
    pub method: String,
    /// Cumulative undiscounted reward R^π.
    pub reward: f64,
    /// Normalised score (R^π − R^rand)/(R* − R^rand) with the replicate-and-mass means of the
    /// normalisers; NaN for the normalisers' own rows.
    pub score: f64,
    /// The episode ended in a crash.
    pub crashed: bool,
    /// Steps driven.
    pub steps: usize,
    /// Mean forward speed, m/s.
    pub mean_speed: f64,
}

/// Two-sided 97.5% quantile of Student's t with `df` degrees of freedom.
pub fn t_quantile_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        31..=60 => 2.042 - (df - 30) as f64 * (2.042 - 2.000) / 30.0,
        61..=120 => 2.000 - (df - 60) as f64 * (2.000 - 1.980) / 60.0,
        _ => 1.960,
    }
}

/// Mean and the half-width of its 95% t-interval (NaN half-width with fewer than two values).
pub fn mean_ci95(xs: &[f64]) -> (f64, f64) {
    let n = xs.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, t_quantile_975(n - 1) * (var / n as f64).sqrt())
}

/// One cell of the table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Mean normalised score.
    pub mean: f64,
    /// 95% CI half-width.
    pub ci: f64,
    /// Trials in the cell.
    pub n: usize,
    /// Fraction of trials that crashed.
    pub crash_rate: f64,
}

/// Scores by mass (rows) and method (columns, `Method::ALL` order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreTable {
    /// Row masses, kg.
    pub masses: Vec<f64>,
    /// `cells[row][column]`.
    pub cells: Vec<Vec<Cell>>,
}

impl ScoreTable {
    /// Aggregate the trial records of the eight methods.
    pub fn from_records(masses: &[f64], records: &[TrialRecord]) -> Self {
        let cells = masses
            .iter()
            .map(|&m| {
                Method::ALL
                    .iter()
                    .map(|meth| {
                        let rows: Vec<&TrialRecord> = records
                            .iter()
                            .filter(|r| r.mass == m && r.method == meth.label())
                            .collect();
                        let scores: Vec<f64> = rows.iter().map(|r| r.score).collect();
                        let (mean, ci) = mean_ci95(&scores);
                        let crashes = rows.iter().filter(|r| r.crashed).count();
                        Cell {
                            mean,
                            ci,
                            n: rows.len(),
                            crash_rate: if rows.is_empty() {
                                f64::NAN
                            } else {
                                crashes as f64 / rows.len() as f64
                            },
                        }
                    })
                    .collect()
            })
            .collect();
        Self {
            masses: masses.to_vec(),
            cells,
        }
    }

    /// Markdown: our scores ± CI, then the paper's row beneath each mass.
    pub fn markdown(&self) -> String {
        let mut s = String::from("| mass | ");
        for m in Method::ALL {
            let _ = write!(s, "{} | ", m.label());
        }
        s.push_str("\n|---|");
        for _ in Method::ALL {
            s.push_str("---|");
        }
        s.push('\n');
        for (row, &mass) in self.masses.iter().enumerate() {
            let _ = write!(s, "| {mass} kg (ours) | ");
            for c in &self.cells[row] {
                let _ = write!(s, "{:.2} ± {:.2} | ", c.mean, c.ci);
            }
            s.push('\n');
            if let Some((_, paper)) = PAPER_TABLE.iter().find(|(m, _)| *m == mass) {
                let _ = write!(s, "| {mass} kg (paper) | ");
                for v in paper {
                    let _ = write!(s, "{v:.2} | ");
                }
                s.push('\n');
            }
        }
        s
    }

    /// Markdown table of crash rates.
    pub fn crash_markdown(&self) -> String {
        let mut s = String::from("| mass | ");
        for m in Method::ALL {
            let _ = write!(s, "{} | ", m.label());
        }
        s.push_str("\n|---|");
        for _ in Method::ALL {
            s.push_str("---|");
        }
        s.push('\n');
        for (row, &mass) in self.masses.iter().enumerate() {
            let _ = write!(s, "| {mass} kg | ");
            for c in &self.cells[row] {
                let _ = write!(s, "{:.2} | ", c.crash_rate);
            }
            s.push('\n');
        }
        s
    }

    /// A grouped bar chart (one group per mass, one bar per method) with CI whiskers, as SVG.
    pub fn svg(&self) -> String {
        const COLOURS: [&str; 8] = [
            "#9e9e9e", "#64b5f6", "#1565c0", "#bdbdbd", "#81c784", "#2e7d32", "#ffb74d", "#e57373",
        ];
        let (w, h) = (900.0, 420.0);
        let (left, right, top, bottom) = (60.0, 20.0, 30.0, 90.0);
        let plot_w = w - left - right;
        let plot_h = h - top - bottom;
        let finite = self
            .cells
            .iter()
            .flatten()
            .flat_map(|c| [c.mean - c.ci.max(0.0), c.mean + c.ci.max(0.0), c.mean])
            .filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((0.0f64, 1.0f64), |(l, u), v| (l.min(v), u.max(v)));
        let y = |v: f64| top + plot_h * (hi - v) / (hi - lo);
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
        );
        let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
        let _ = writeln!(
            s,
            r#"<text x="{}" y="18" text-anchor="middle" font-size="14">Normalised score by chassis mass (mean ± 95% CI)</text>"#,
            w / 2.0
        );
        // Axis with ticks every 0.25.
        let mut t = (lo / 0.25).floor() * 0.25;
        while t <= hi + 1e-9 {
            let yy = y(t);
            let _ = writeln!(
                s,
                r##"<line x1="{left}" x2="{}" y1="{yy:.1}" y2="{yy:.1}" stroke="{}" stroke-width="1"/><text x="{}" y="{:.1}" text-anchor="end">{t:.2}</text>"##,
                w - right,
                if t.abs() < 1e-9 { "#000" } else { "#e0e0e0" },
                left - 6.0,
                yy + 4.0
            );
            t += 0.25;
        }
        let groups = self.masses.len().max(1) as f64;
        let group_w = plot_w / groups;
        let bar_w = group_w * 0.8 / Method::ALL.len() as f64;
        for (row, &mass) in self.masses.iter().enumerate() {
            let gx = left + group_w * row as f64 + group_w * 0.1;
            for (col, c) in self.cells[row].iter().enumerate() {
                if !c.mean.is_finite() {
                    continue;
                }
                let x = gx + bar_w * col as f64;
                let (y0, y1) = (y(0.0), y(c.mean));
                let _ = writeln!(
                    s,
                    r#"<rect x="{x:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}"/>"#,
                    y0.min(y1),
                    bar_w * 0.9,
                    (y0 - y1).abs(),
                    COLOURS[col]
                );
                if c.ci.is_finite() {
                    let cx = x + bar_w * 0.45;
                    let _ = writeln!(
                        s,
                        r#"<line x1="{cx:.1}" x2="{cx:.1}" y1="{:.1}" y2="{:.1}" stroke="black"/>"#,
                        y(c.mean - c.ci),
                        y(c.mean + c.ci)
                    );
                }
            }
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{mass} kg</text>"#,
                gx + group_w * 0.4,
                h - bottom + 18.0
            );
        }
        for (col, m) in Method::ALL.iter().enumerate() {
            let lx = left + (col % 4) as f64 * 200.0;
            let ly = h - bottom + 40.0 + (col / 4) as f64 * 18.0;
            let _ = writeln!(
                s,
                r#"<rect x="{lx}" y="{}" width="12" height="12" fill="{}"/><text x="{}" y="{}">{}</text>"#,
                ly - 10.0,
                COLOURS[col],
                lx + 16.0,
                ly,
                m.label()
            );
        }
        s.push_str("</svg>\n");
        s
    }
}

/// Write every trial as CSV.
pub fn write_csv(path: &Path, records: &[TrialRecord]) -> io::Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(io::Error::other)?;
    for r in records {
        w.serialize(r).map_err(io::Error::other)?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ci_matches_hand_computation() {
        // mean 2, sd 1, n 4: half-width = 3.182 × 1/2.
        let (m, h) = mean_ci95(&[1.0, 2.0, 3.0, 2.0]);
        assert!((m - 2.0).abs() < 1e-12);
        let sd = (2.0f64 / 3.0).sqrt();
        assert!((h - 3.182 * sd / 2.0).abs() < 1e-9);
    }

    #[test]
    fn table_aggregates_by_mass_and_method() {
        let rec = |mass, method: Method, score| TrialRecord {
            replicate: 0,
            trial: 0,
            mass,
            method: method.label().into(),
            reward: 0.0,
            score,
            crashed: score < 0.5,
            steps: 1,
            mean_speed: 0.0,
        };
        let records = vec![
            rec(15.0, Method::Dr, 0.8),
            rec(15.0, Method::Dr, 0.4),
            rec(20.0, Method::Dr, 1.0),
        ];
        let t = ScoreTable::from_records(&[15.0, 20.0], &records);
        let c = t.cells[0][2];
        assert_eq!(c.n, 2);
        assert!((c.mean - 0.6).abs() < 1e-12);
        assert!((c.crash_rate - 0.5).abs() < 1e-12);
        assert_eq!(t.cells[1][0].n, 0);
        assert!(t.svg().starts_with("<svg"));
        assert!(t.markdown().contains("| 15 kg (paper) | 0.64"));
    }
}
