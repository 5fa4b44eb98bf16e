//! Outputs of `offroad` (docs/design.md §6): the trials CSV, Table II's layout with 95% CIs and
//! the paper's numbers beside ours, the hazard check, and SVG plots (the terrain with each
//! method's paths, one bar chart per metric).
use super::experiment::{leg_label, LegRun, OffroadError, OffroadSettings, PlanRecord, METHODS};
use super::operator::LogSummary;
use super::terrain::Terrain;
use crate::report::{mean_ci95, BarChart, BarSeries, MeanCi, PALETTE};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::io;
use std::path::Path;

/// One closed-loop trial of one method on one leg (docs/design.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// Terrain seed.
    pub terrain: u64,
    /// Leg index (0 = S→A).
    pub leg: usize,
    /// Leg label (the waypoint it ends at).
    pub waypoint: String,
    /// Method label.
    pub method: String,
    /// Trial number.
    pub trial: usize,
    /// Reached the waypoint.
    pub success: bool,
    /// `tipped`, `stalled`, `off_map`, `timeout` or empty.
    pub failure: String,
    /// Seconds driven.
    pub time_s: f64,
    /// Mean |pitch| over the drive, degrees.
    pub mean_abs_pitch_deg: f64,
    /// Largest tilt, degrees.
    pub max_tilt_deg: f64,
    /// Share of steps at the fastest speed command.
    pub fast_share: f64,
}

fn failure_label(r: &LegRun) -> String {
    match (r.success, r.failure) {
        (true, _) => String::new(),
        (false, Some(f)) => serde_json::to_value(f)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default(),
        (false, None) => "timeout".into(),
    }
}

impl TrialRecord {
    /// The row of trial `trial` of `method` on leg `leg` of terrain `terrain`.
    pub fn new(terrain: u64, leg: usize, method: &str, trial: usize, r: &LegRun) -> Self {
        Self {
            terrain,
            leg,
            waypoint: leg_label(leg),
            method: method.into(),
            trial,
            success: r.success,
            failure: failure_label(r),
            time_s: r.time_s,
            mean_abs_pitch_deg: r.mean_abs_pitch_deg,
            max_tilt_deg: r.max_tilt_deg,
            fast_share: r.fast_share,
        }
    }
}

/// One drive of the hazard check (same columns as a trial; `method` is the controller; §6).
pub type HazardRecord = TrialRecord;

/// A drawn path (first terrain, first trials; docs/design.md §6).
#[derive(Debug, Clone, PartialEq)]
pub struct PathRecord {
    /// Leg index.
    pub leg: usize,
    /// Method label.
    pub method: String,
    /// Whether the trial succeeded.
    pub success: bool,
    /// (x, y) per control step.
    pub path: Vec<[f64; 2]>,
}

/// One waypoint row of the paper's Table II; each pair is (DR, RG), times and pitches as
/// (mean, the paper's ±).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperRow {
    /// Waypoint label.
    pub waypoint: &'static str,
    /// Success rate.
    pub success: [f64; 2],
    /// Traversal time, s.
    pub time: [(f64, f64); 2],
    /// Mean pitch θ_y, degrees.
    pub pitch: [(f64, f64); 2],
}

/// The paper's Table II (DR and RG on the Jackal, 10 runs each; docs/design.md §6).
pub const PAPER_TABLE_II: [PaperRow; 3] = [
    PaperRow {
        waypoint: "A",
        success: [0.8, 0.5],
        time: [(23.73, 1.28), (21.62, 2.11)],
        pitch: [(1.91, 0.67), (2.93, 0.81)],
    },
    PaperRow {
        waypoint: "B",
        success: [0.6, 0.3],
        time: [(21.76, 3.88), (26.27, 4.6)],
        pitch: [(3.48, 1.2), (4.79, 0.77)],
    },
    PaperRow {
        waypoint: "C",
        success: [0.9, 0.8],
        time: [(34.66, 1.7), (31.66, 2.21)],
        pitch: [(2.41, 0.46), (2.42, 1.02)],
    },
];

/// One cell: success rate, traversal time of successes, mean |pitch| of successes.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Success rate with its CI (over trials, all terrains pooled: Student-t on the 0/1
    /// outcomes).
    pub success: MeanCi,
    /// Traversal time of successful trials, s.
    pub time: MeanCi,
    /// Mean |pitch| of successful trials, degrees.
    pub pitch: MeanCi,
    /// Share of failures that were tip-overs.
    pub tipped: f64,
    /// Success rate on each terrain, in seed order (the terrain-to-terrain spread that the
    /// pooled CI does not show).
    pub per_terrain: Vec<f64>,
}

/// The aggregated table: legs × methods (docs/design.md §6).
#[derive(Debug, Clone, PartialEq)]
pub struct OffroadTable {
    /// Leg labels.
    pub legs: Vec<String>,
    /// Method labels.
    pub methods: Vec<String>,
    /// `cells[leg][method]`.
    pub cells: Vec<Vec<Cell>>,
}

fn cell_of(rows: &[&TrialRecord]) -> Cell {
    let success: Vec<f64> = rows
        .iter()
        .map(|r| f64::from(u8::from(r.success)))
        .collect();
    let ok: Vec<&&TrialRecord> = rows.iter().filter(|r| r.success).collect();
    let fails = rows.iter().filter(|r| !r.success).count();
    let tipped = rows.iter().filter(|r| r.failure == "tipped").count();
    let mut seeds: Vec<u64> = rows.iter().map(|r| r.terrain).collect();
    seeds.sort_unstable();
    seeds.dedup();
    let per_terrain = seeds
        .iter()
        .map(|&t| {
            let on: Vec<&&TrialRecord> = rows.iter().filter(|r| r.terrain == t).collect();
            on.iter().filter(|r| r.success).count() as f64 / on.len().max(1) as f64
        })
        .collect();
    Cell {
        per_terrain,
        success: mean_ci95(&success),
        time: mean_ci95(&ok.iter().map(|r| r.time_s).collect::<Vec<_>>()),
        pitch: mean_ci95(&ok.iter().map(|r| r.mean_abs_pitch_deg).collect::<Vec<_>>()),
        tipped: if fails > 0 {
            tipped as f64 / fails as f64
        } else {
            f64::NAN
        },
    }
}

impl OffroadTable {
    /// Aggregate `records` over `legs` legs and `methods`.
    pub fn from_records(legs: usize, methods: &[String], records: &[TrialRecord]) -> Self {
        let cells = (0..legs)
            .map(|leg| {
                methods
                    .iter()
                    .map(|m| {
                        let rows: Vec<&TrialRecord> = records
                            .iter()
                            .filter(|r| r.leg == leg && &r.method == m)
                            .collect();
                        cell_of(&rows)
                    })
                    .collect()
            })
            .collect();
        Self {
            legs: (0..legs).map(leg_label).collect(),
            methods: methods.to_vec(),
            cells,
        }
    }

    /// The table in Table II's layout (one row per waypoint and method), the paper's DR and RG
    /// rows beside ours.
    pub fn markdown(&self) -> String {
        let f = |c: &MeanCi, d: usize| {
            if !c.mean.is_finite() {
                "—".to_string()
            } else if c.half_width.is_finite() {
                format!("{:.*} ± {:.*}", d, c.mean, d, c.half_width)
            } else {
                format!("{:.*}", d, c.mean)
            }
        };
        let mut s = String::from(
            "| Waypoint | Method | Success rate | per terrain | Traversal time (s) | Mean \\|pitch\\| (°) | n | tip share of failures | paper success | paper time (s) | paper pitch (°) |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for (l, leg) in self.legs.iter().enumerate() {
            let paper = PAPER_TABLE_II.iter().find(|p| p.waypoint == leg);
            for (m, method) in self.methods.iter().enumerate() {
                let c = &self.cells[l][m];
                let col = match method.as_str() {
                    "DR" => Some(0),
                    "Regression" => Some(1),
                    _ => None,
                };
                let (ps, pt, pp) = match (paper, col) {
                    (Some(p), Some(k)) => (
                        format!("{:.1}", p.success[k]),
                        format!("{:.2} ± {:.2}", p.time[k].0, p.time[k].1),
                        format!("{:.2} ± {:.2}", p.pitch[k].0, p.pitch[k].1),
                    ),
                    _ => ("".into(), "".into(), "".into()),
                };
                let tip = if c.tipped.is_finite() {
                    format!("{:.2}", c.tipped)
                } else {
                    "—".into()
                };
                let _ = writeln!(
                    s,
                    "| {leg} | {method} | {} | {} | {} | {} | {} | {tip} | {ps} | {pt} | {pp} |",
                    f(&c.success, 2),
                    c.per_terrain
                        .iter()
                        .map(|v| format!("{v:.2}"))
                        .collect::<Vec<_>>()
                        .join(" / "),
                    f(&c.time, 1),
                    f(&c.pitch, 2),
                    c.success.n
                );
            }
        }
        s
    }

    /// One bar chart per metric: (file name, SVG).
    pub fn charts(&self) -> Vec<(&'static str, String)> {
        let metric = |title: &str, y: &str, pick: &dyn Fn(&Cell) -> MeanCi| {
            BarChart {
                title: title.into(),
                y_label: y.into(),
                groups: self.legs.iter().map(|l| format!("→ {l}")).collect(),
                series: self
                    .methods
                    .iter()
                    .enumerate()
                    .map(|(m, name)| BarSeries {
                        name: name.clone(),
                        colour: PALETTE[m % PALETTE.len()].to_string(),
                        values: self
                            .cells
                            .iter()
                            .map(|row| {
                                let c = pick(&row[m]);
                                (c.mean, c.half_width)
                            })
                            .collect(),
                    })
                    .collect(),
            }
            .to_svg()
        };
        vec![
            (
                "success.svg",
                metric(
                    "Success rate per leg (mean ± 95% CI)",
                    "success rate",
                    &|c| c.success,
                ),
            ),
            (
                "time.svg",
                metric(
                    "Traversal time of successful runs (mean ± 95% CI)",
                    "time (s)",
                    &|c| c.time,
                ),
            ),
            (
                "pitch.svg",
                metric(
                    "Mean |pitch| of successful runs (mean ± 95% CI)",
                    "|pitch| (°)",
                    &|c| c.pitch,
                ),
            ),
        ]
    }
}

/// The hazard check as markdown: per leg and controller, success rate and tip-overs (§6).
pub fn hazard_markdown(legs: usize, hazard: &[HazardRecord]) -> String {
    let mut s = String::from(
        "| Waypoint | Controller | Success rate | Tipped | Stalled | Other failures | Mean fast share | n |\n|---|---|---|---|---|---|---|---|\n",
    );
    for leg in 0..legs {
        for name in ["direct_fast", "direct_slow", "operator"] {
            let rows: Vec<&HazardRecord> = hazard
                .iter()
                .filter(|r| r.leg == leg && r.method == name)
                .collect();
            let n = rows.len().max(1) as f64;
            let count = |f: &dyn Fn(&&HazardRecord) -> bool| rows.iter().filter(|r| f(r)).count();
            let _ = writeln!(
                s,
                "| {} | {name} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} |",
                leg_label(leg),
                count(&|r| r.success) as f64 / n,
                count(&|r| r.failure == "tipped") as f64 / n,
                count(&|r| r.failure == "stalled") as f64 / n,
                count(&|r| !r.success && r.failure != "tipped" && r.failure != "stalled") as f64
                    / n,
                rows.iter().map(|r| r.fast_share).sum::<f64>() / n,
                rows.len()
            );
        }
    }
    s
}

/// The terrain (elevation shading, slope > 0.3 in red) with each method's drawn paths
/// (docs/design.md §2.1, §6).
pub fn terrain_svg(terrain: &Terrain, paths: &[PathRecord], methods: &[String]) -> String {
    let [x0, x1, y0, y1] = terrain.map.geometry().extent();
    let (w, h) = (640.0, 640.0);
    let legend = 170.0;
    let px = |x: f64| (x - x0) / (x1 - x0) * w;
    let py = |y: f64| h - (y - y0) / (y1 - y0) * h;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{h}" viewBox="0 0 {} {h}" font-family="sans-serif" font-size="12">"#,
        w + legend,
        w + legend
    );
    let _ = writeln!(
        s,
        r#"<rect width="{}" height="{h}" fill="white"/>"#,
        w + legend
    );
    let cells = 80;
    let (dx, dy) = ((x1 - x0) / cells as f64, (y1 - y0) / cells as f64);
    let heights: Vec<f64> = (0..cells * cells)
        .map(|k| {
            let (i, j) = (k % cells, k / cells);
            let (x, y) = (x0 + (i as f64 + 0.5) * dx, y0 + (j as f64 + 0.5) * dy);
            terrain.map.elevation(x, y).unwrap_or(0.0)
        })
        .collect();
    let lo = heights.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = heights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    for (k, &z) in heights.iter().enumerate() {
        let (i, j) = (k % cells, k / cells);
        let (x, y) = (x0 + i as f64 * dx, y0 + j as f64 * dy);
        let t = ((z - lo) / (hi - lo).max(1e-9)).clamp(0.0, 1.0);
        // Low green-grey to high brown.
        let (r, g, b) = (
            (190.0 + 60.0 * t) as u8,
            (215.0 - 80.0 * t) as u8,
            (180.0 - 110.0 * t) as u8,
        );
        let slope = super::env::slope_at(terrain, x + 0.5 * dx, y + 0.5 * dy).unwrap_or(0.0);
        let fill = if slope > 0.3 {
            "#c0392b".to_string()
        } else {
            format!("rgb({r},{g},{b})")
        };
        let _ = writeln!(
            s,
            r#"<rect x="{:.1}" y="{:.1}" width="{:.2}" height="{:.2}" fill="{fill}" fill-opacity="{}"/>"#,
            px(x),
            py(y + dy),
            w / cells as f64 + 0.3,
            h / cells as f64 + 0.3,
            if slope > 0.3 { 0.45 } else { 1.0 }
        );
    }
    for (m, name) in methods.iter().enumerate() {
        let colour = PALETTE[m % PALETTE.len()];
        for p in paths.iter().filter(|p| &p.method == name) {
            let pts: Vec<String> = p
                .path
                .iter()
                .map(|q| format!("{:.1},{:.1}", px(q[0]), py(q[1])))
                .collect();
            let _ = writeln!(
                s,
                r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="1.6" stroke-opacity="0.85"{}/>"#,
                pts.join(" "),
                if p.success {
                    ""
                } else {
                    r#" stroke-dasharray="4 3""#
                }
            );
            if let (false, Some(end)) = (p.success, p.path.last()) {
                let _ = writeln!(
                    s,
                    r#"<text x="{:.1}" y="{:.1}" fill="{colour}" text-anchor="middle" font-size="14">✕</text>"#,
                    px(end[0]),
                    py(end[1]) + 5.0
                );
            }
        }
        let ly = 40.0 + 20.0 * m as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{}" x2="{}" y1="{ly}" y2="{ly}" stroke="{colour}" stroke-width="2"/><text x="{}" y="{}">{name}</text>"#,
            w + 10.0,
            w + 32.0,
            w + 38.0,
            ly + 4.0
        );
    }
    for (k, p) in terrain.waypoints.iter().enumerate() {
        let label = if k == 0 {
            "S".to_string()
        } else {
            leg_label(k - 1)
        };
        let _ = writeln!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="6" fill="black"/><text x="{:.1}" y="{:.1}" font-size="16" font-weight="bold">{label}</text>"#,
            px(p[0]),
            py(p[1]),
            px(p[0]) + 8.0,
            py(p[1]) - 8.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" font-size="11">red: slope &gt; 0.3</text><text x="{}" y="{}" font-size="11">dashed ✕: failed</text><text x="{}" y="{}" font-size="11">terrain seed {}</text>"#,
        w + 10.0,
        60.0 + 20.0 * methods.len() as f64,
        w + 10.0,
        78.0 + 20.0 * methods.len() as f64,
        w + 10.0,
        96.0 + 20.0 * methods.len() as f64,
        terrain.seed
    );
    s.push_str("</svg>\n");
    s
}

/// Write rows as CSV (docs/design.md §6).
pub fn write_csv(path: &Path, records: &[TrialRecord]) -> io::Result<()> {
    let mut w = csv::Writer::from_path(path).map_err(io::Error::other)?;
    for r in records {
        w.serialize(r).map_err(io::Error::other)?;
    }
    w.flush()
}

fn write_text(dir: &Path, name: &str, text: &str) -> Result<(), OffroadError> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|source| OffroadError::Io { path, source })
}

/// Write every output into `dir`: trials.csv, hazard.csv, table.md, settings.json, logs.json,
/// plans.json, paths.csv, terrain.svg, success.svg, time.svg, pitch.svg.
#[allow(clippy::too_many_arguments)]
pub fn write_outputs(
    dir: &Path,
    s: &OffroadSettings,
    terrain: &Terrain,
    trials: &[TrialRecord],
    hazard: &[HazardRecord],
    paths: &[PathRecord],
    logs: &[LogSummary],
    plans: &[PlanRecord],
) -> Result<OffroadTable, OffroadError> {
    let io = |path: std::path::PathBuf| move |source| OffroadError::Io { path, source };
    let csv = dir.join("trials.csv");
    write_csv(&csv, trials).map_err(io(csv.clone()))?;
    let hz = dir.join("hazard.csv");
    write_csv(&hz, hazard).map_err(io(hz.clone()))?;
    let legs = s.terrain.waypoints.len() - 1;
    let methods: Vec<String> = METHODS.iter().map(|m| m.0.label().to_string()).collect();
    let table = OffroadTable::from_records(legs, &methods, trials);
    write_text(dir, "settings.json", &to_json(s)?)?;
    write_text(dir, "logs.json", &to_json(&logs)?)?;
    write_text(dir, "plans.json", &to_json(&plans)?)?;
    let md = format!(
        "# offroad (seed {}, {} terrain(s), {} trials per leg and method per terrain)\n\n{}\n## Hazard check (the direct route driven fast and slow, and the operator)\n\n{}\n## Learned failure probability per control step (mean over the terrains' plans)\n\nSteep: supporting states at slope > {}; flat: < {}. Fast / slow: the fastest / slowest speed command, every turn rate.\n\n{}",
        s.seed,
        s.terrains,
        s.trials_per_leg,
        table.markdown(),
        hazard_markdown(legs, hazard),
        s.planning.steep_slope,
        s.planning.flat_slope,
        failure_markdown(legs, &methods, plans)
    );
    write_text(dir, "table.md", &md)?;
    write_text(dir, "terrain.svg", &terrain_svg(terrain, paths, &methods))?;
    let mut p = String::from("leg,method,path,success,step,x,y\n");
    for (k, path) in paths.iter().enumerate() {
        for (i, q) in path.path.iter().enumerate() {
            let _ = writeln!(
                p,
                "{},{},{k},{},{i},{:.3},{:.3}",
                path.leg, path.method, path.success, q[0], q[1]
            );
        }
    }
    write_text(dir, "paths.csv", &p)?;
    for (name, svg) in table.charts() {
        write_text(dir, name, &svg)?;
    }
    Ok(table)
}

/// The learned failure probabilities per leg and method, averaged over the terrains'
/// plans (`plans.json` has them per plan; docs/design.md §3.6).
pub fn failure_markdown(legs: usize, methods: &[String], plans: &[PlanRecord]) -> String {
    let mut s = String::from(
        "| Waypoint | Method | p(fail) fast, steep | max fast, steep | p(fail) slow, steep | p(fail) fast, flat | mean failure mass | plans |\n|---|---|---|---|---|---|---|---|\n",
    );
    for leg in 0..legs {
        for m in methods {
            let ps: Vec<&PlanRecord> = plans
                .iter()
                .filter(|p| p.leg == leg && &p.method == m)
                .collect();
            let mean = |f: &dyn Fn(&PlanRecord) -> f64| {
                let v: Vec<f64> = ps.iter().map(|p| f(p)).filter(|x| x.is_finite()).collect();
                if v.is_empty() {
                    "—".to_string()
                } else {
                    format!("{:.4}", v.iter().sum::<f64>() / v.len() as f64)
                }
            };
            let _ = writeln!(
                s,
                "| {} | {m} | {} | {} | {} | {} | {} | {} |",
                leg_label(leg),
                mean(&|p| p.failure.fast_steep),
                mean(&|p| p.failure.fast_steep_max),
                mean(&|p| p.failure.slow_steep),
                mean(&|p| p.failure.fast_flat),
                mean(&|p| p.failure.mean_failure_mass),
                ps.len()
            );
        }
    }
    s
}

fn to_json<T: Serialize>(v: &T) -> Result<String, OffroadError> {
    serde_json::to_string_pretty(v).map_err(|e| OffroadError::Settings(e.to_string()))
}
