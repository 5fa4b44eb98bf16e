//! Small reporting helpers shared by the experiments: mean ± 95% CI and hand-written SVG plots.
use std::fmt::Write as _;

/// A sample mean with the half-width of its two-sided 95% Student-t confidence interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeanCi {
    /// Sample mean (NaN for an empty sample).
    pub mean: f64,
    /// Half-width of the 95% CI (NaN with fewer than two values).
    pub half_width: f64,
    /// Sample size.
    pub n: usize,
}

/// Two-sided 97.5% quantile of Student's t with `df` degrees of freedom.
pub fn t_quantile_975(df: usize) -> f64 {
    // Exact table for small df; the Cornish–Fisher expansion is within 1e-3 beyond.
    const TABLE: [f64; 10] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    ];
    match df {
        0 => f64::NAN,
        1..=10 => TABLE[df - 1],
        _ => {
            let z: f64 = 1.959_963_985;
            let n = df as f64;
            z + (z.powi(3) + z) / (4.0 * n)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * n * n)
        }
    }
}

/// Mean and 95% CI half-width of a sample.
pub fn mean_ci95(values: &[f64]) -> MeanCi {
    let n = values.len();
    if n == 0 {
        return MeanCi {
            mean: f64::NAN,
            half_width: f64::NAN,
            n,
        };
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return MeanCi {
            mean,
            half_width: f64::NAN,
            n,
        };
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    MeanCi {
        mean,
        half_width: t_quantile_975(n - 1) * (var / n as f64).sqrt(),
        n,
    }
}

/// One series of a line plot: a name, a colour and (x, mean ± half-width) points.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// SVG colour.
    pub colour: String,
    /// Points `(x, y, error half-width)`; NaN errors draw no bar.
    pub points: Vec<(f64, f64, f64)>,
}

/// A line plot with error bars, rendered as a standalone SVG document.
#[derive(Debug, Clone)]
pub struct LinePlot {
    /// Title above the axes.
    pub title: String,
    /// x-axis label.
    pub x_label: String,
    /// y-axis label.
    pub y_label: String,
    /// The series.
    pub series: Vec<Series>,
}

/// A colour-blind-safe palette (Okabe–Ito).
pub const PALETTE: [&str; 6] = [
    "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9",
];

fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= target as f64 + 0.5)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() * step;
    let mut ticks = Vec::new();
    let mut t = first;
    while t <= hi + 1e-9 * span {
        ticks.push(if t.abs() < 1e-12 * span { 0.0 } else { t });
        t += step;
    }
    ticks
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl LinePlot {
    /// Render to SVG text (640 × 420 px).
    pub fn to_svg(&self) -> String {
        let (w, h) = (640.0, 420.0);
        let (ml, mr, mt, mb) = (78.0, 150.0, 40.0, 56.0);
        let pts = || self.series.iter().flat_map(|s| s.points.iter());
        let finite = |v: f64| v.is_finite();
        let xs: Vec<f64> = pts().map(|p| p.0).filter(|v| finite(*v)).collect();
        let ys: Vec<f64> = pts()
            .flat_map(|p| {
                let e = if p.2.is_finite() { p.2 } else { 0.0 };
                [p.1 - e, p.1 + e]
            })
            .filter(|v| finite(*v))
            .collect();
        let (mut x0, mut x1) = min_max(&xs).unwrap_or((0.0, 1.0));
        let (mut y0, mut y1) = min_max(&ys).unwrap_or((0.0, 1.0));
        if x1 - x0 < 1e-12 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        let pad = 0.06 * (y1 - y0).max(1e-9 * y1.abs().max(1.0));
        y0 -= pad;
        y1 += pad;
        let xpad = 0.04 * (x1 - x0);
        let (x0, x1) = (x0 - xpad, x1 + xpad);
        let px = |x: f64| ml + (x - x0) / (x1 - x0) * (w - ml - mr);
        let py = |y: f64| h - mb - (y - y0) / (y1 - y0) * (h - mt - mb);
        let mut s = svg_frame(w, h, ml, mr, &self.title);
        y_grid(&mut s, (y0, y1), &py, ml, w - mr);
        for t in nice_ticks(x0, x1, 6) {
            let x = px(t);
            let _ = writeln!(
                s,
                r##"<line x1="{x:.1}" x2="{x:.1}" y1="{mt}" y2="{}" stroke="#eee"/><text x="{x:.1}" y="{}" text-anchor="middle">{}</text>"##,
                h - mb,
                h - mb + 18.0,
                fmt_tick(t)
            );
        }
        let _ = writeln!(
            s,
            r#"<rect x="{ml}" y="{mt}" width="{}" height="{}" fill="none" stroke="black"/>"#,
            w - ml - mr,
            h - mt - mb
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            (ml + w - mr) / 2.0,
            h - 14.0,
            escape(&self.x_label)
        );
        let _ = writeln!(
            s,
            r#"<text transform="translate(18,{}) rotate(-90)" text-anchor="middle">{}</text>"#,
            (mt + h - mb) / 2.0,
            escape(&self.y_label)
        );
        for (k, ser) in self.series.iter().enumerate() {
            let c = &ser.colour;
            let path: Vec<String> = ser
                .points
                .iter()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .map(|p| format!("{:.1},{:.1}", px(p.0), py(p.1)))
                .collect();
            let _ = writeln!(
                s,
                r#"<polyline points="{}" fill="none" stroke="{c}" stroke-width="2"/>"#,
                path.join(" ")
            );
            for &(x, y, e) in &ser.points {
                if !(x.is_finite() && y.is_finite()) {
                    continue;
                }
                if e.is_finite() && e > 0.0 {
                    let _ = writeln!(
                        s,
                        r#"<line x1="{0:.1}" x2="{0:.1}" y1="{1:.1}" y2="{2:.1}" stroke="{c}"/><line x1="{3:.1}" x2="{4:.1}" y1="{1:.1}" y2="{1:.1}" stroke="{c}"/><line x1="{3:.1}" x2="{4:.1}" y1="{2:.1}" y2="{2:.1}" stroke="{c}"/>"#,
                        px(x),
                        py(y - e),
                        py(y + e),
                        px(x) - 4.0,
                        px(x) + 4.0
                    );
                }
                let _ = writeln!(
                    s,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="3.5" fill="{c}"/>"#,
                    px(x),
                    py(y)
                );
            }
            let ly = mt + 14.0 + 20.0 * k as f64;
            let lx = w - mr + 12.0;
            let _ = writeln!(
                s,
                r#"<line x1="{lx}" x2="{}" y1="{ly}" y2="{ly}" stroke="{c}" stroke-width="2"/><text x="{}" y="{}">{}</text>"#,
                lx + 22.0,
                lx + 28.0,
                ly + 4.0,
                escape(&ser.name)
            );
        }
        s.push_str("</svg>\n");
        s
    }
}

/// The opening of a chart's SVG: the element, a white background and the title centred over
/// the plot area between the margins `ml` and `mr`.
fn svg_frame(w: f64, h: f64, ml: f64, mr: f64, title: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="14">{}</text>"#,
        (ml + w - mr) / 2.0,
        escape(title)
    );
    s
}

/// Horizontal grid lines with their labels at nice ticks over `y0..y1`, from `ml` to `x_right`.
fn y_grid(s: &mut String, (y0, y1): (f64, f64), py: &dyn Fn(f64) -> f64, ml: f64, x_right: f64) {
    for t in nice_ticks(y0, y1, 6) {
        let y = py(t);
        let _ = writeln!(
            s,
            r##"<line x1="{ml}" x2="{x_right}" y1="{y:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{}" y="{:.1}" text-anchor="end">{}</text>"##,
            ml - 6.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
}

/// A grouped bar chart with 95% CI whiskers: one group per category, one bar per series
/// (used by `offroad`; docs/design.md §6).
#[derive(Debug, Clone)]
pub struct BarChart {
    /// Title above the axes.
    pub title: String,
    /// y-axis label.
    pub y_label: String,
    /// Group labels along the x axis.
    pub groups: Vec<String>,
    /// The series, one bar per group each.
    pub series: Vec<BarSeries>,
}

/// One series of a [`BarChart`].
#[derive(Debug, Clone)]
pub struct BarSeries {
    /// Legend label.
    pub name: String,
    /// SVG colour.
    pub colour: String,
    /// One (mean, CI half-width) per group; a NaN mean draws no bar, a NaN half-width no whisker.
    pub values: Vec<(f64, f64)>,
}

impl BarChart {
    /// Render to SVG text (760 × 420 px); the y axis starts at 0 unless a value is negative.
    pub fn to_svg(&self) -> String {
        let (w, h) = (760.0, 420.0);
        let (ml, mr, mt, mb) = (70.0, 150.0, 40.0, 50.0);
        let vals = self
            .series
            .iter()
            .flat_map(|s| s.values.iter())
            .flat_map(|&(m, e)| {
                let e = if e.is_finite() { e } else { 0.0 };
                [m - e, m + e]
            });
        let finite: Vec<f64> = vals.filter(|v| v.is_finite()).collect();
        let (lo, hi) = min_max(&finite).unwrap_or((0.0, 1.0));
        let (y0, mut y1) = (lo.min(0.0), hi.max(0.0));
        if y1 - y0 < 1e-12 {
            y1 = y0 + 1.0;
        }
        let y1 = y1 + 0.05 * (y1 - y0);
        let py = |y: f64| h - mb - (y - y0) / (y1 - y0) * (h - mt - mb);
        let mut s = svg_frame(w, h, ml, mr, &self.title);
        y_grid(&mut s, (y0, y1), &py, ml, w - mr);
        let _ = writeln!(
            s,
            r#"<text transform="translate(18,{}) rotate(-90)" text-anchor="middle">{}</text>"#,
            (mt + h - mb) / 2.0,
            escape(&self.y_label)
        );
        let groups = self.groups.len().max(1) as f64;
        let group_w = (w - ml - mr) / groups;
        let bar_w = group_w * 0.8 / self.series.len().max(1) as f64;
        for (g, label) in self.groups.iter().enumerate() {
            let gx = ml + group_w * g as f64 + group_w * 0.1;
            for (k, ser) in self.series.iter().enumerate() {
                let colour = &ser.colour;
                let Some(&(m, e)) = ser.values.get(g) else {
                    continue;
                };
                if !m.is_finite() {
                    continue;
                }
                let x = gx + bar_w * k as f64;
                let (ya, yb) = (py(0.0), py(m));
                let _ = writeln!(
                    s,
                    r#"<rect x="{x:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{colour}"/>"#,
                    ya.min(yb),
                    bar_w * 0.9,
                    (ya - yb).abs()
                );
                if e.is_finite() && e > 0.0 {
                    let cx = x + bar_w * 0.45;
                    let _ = writeln!(
                        s,
                        r#"<line x1="{cx:.1}" x2="{cx:.1}" y1="{:.1}" y2="{:.1}" stroke="black"/>"#,
                        py(m - e),
                        py(m + e)
                    );
                }
            }
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                gx + group_w * 0.4,
                h - mb + 18.0,
                escape(label)
            );
        }
        let _ = writeln!(
            s,
            r#"<line x1="{ml}" x2="{}" y1="{:.1}" y2="{:.1}" stroke="black"/>"#,
            w - mr,
            py(0.0),
            py(0.0)
        );
        for (k, ser) in self.series.iter().enumerate() {
            let ly = mt + 14.0 + 20.0 * k as f64;
            let lx = w - mr + 12.0;
            let _ = writeln!(
                s,
                r#"<rect x="{lx}" y="{}" width="12" height="12" fill="{}"/><text x="{}" y="{}">{}</text>"#,
                ly - 10.0,
                ser.colour,
                lx + 18.0,
                ly,
                escape(&ser.name)
            );
        }
        s.push_str("</svg>\n");
        s
    }
}

fn min_max(v: &[f64]) -> Option<(f64, f64)> {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (lo <= hi).then_some((lo, hi))
}

fn fmt_tick(t: f64) -> String {
    if t.abs() >= 1e4 || (t != 0.0 && t.abs() < 1e-2) {
        format!("{t:.1e}")
    } else {
        let s = format!("{t:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ci_matches_a_hand_computation() {
        // Mean 2, sample variance 2/3, n = 4: half-width = t(3) · sd / 2.
        let c = mean_ci95(&[1.0, 2.0, 2.0, 3.0]);
        assert_eq!(c.mean, 2.0);
        let sd = (2.0f64 / 3.0).sqrt();
        assert!((c.half_width - 3.182 * sd / 2.0).abs() < 1e-12);
        assert!(mean_ci95(&[5.0]).half_width.is_nan());
        // The expansion meets the normal quantile for large df and 2.042 at df = 30.
        assert!((t_quantile_975(30) - 2.042).abs() < 2e-3);
        assert!((t_quantile_975(100_000) - 1.96).abs() < 1e-3);
    }

    #[test]
    fn bar_chart_draws_one_bar_per_finite_value() {
        let c = BarChart {
            title: "t".into(),
            y_label: "y".into(),
            groups: vec!["A".into(), "B".into()],
            series: vec![
                BarSeries {
                    name: "s0".into(),
                    colour: PALETTE[0].into(),
                    values: vec![(0.5, 0.1), (f64::NAN, 0.0)],
                },
                BarSeries {
                    name: "s1".into(),
                    colour: PALETTE[1].into(),
                    values: vec![(0.2, f64::NAN), (0.7, 0.2)],
                },
            ],
        };
        let svg = c.to_svg();
        // Three bars plus the background and two legend swatches.
        assert_eq!(svg.matches("<rect").count(), 3 + 1 + 2);
        assert!(svg.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn svg_has_one_polyline_per_series() {
        let p = LinePlot {
            title: "a < b".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: (0..3)
                .map(|k| Series {
                    name: format!("s{k}"),
                    colour: PALETTE[k].into(),
                    points: vec![(0.0, k as f64, 0.1), (1.0, 2.0, f64::NAN)],
                })
                .collect(),
        };
        let svg = p.to_svg();
        assert_eq!(svg.matches("<polyline").count(), 3);
        assert!(svg.contains("a &lt; b"));
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    }
}
