//! When does de-biasing pay? Bias and RMSE of Regression, IPW and DR on the confounded synthetic
//! generator (docs/design.md §3.4) against the true mean shift at each query point, as the
//! dataset grows, as the logging policy's confounding strengthens, and as the confounder (the
//! friction feature) weighs more or less in the neighbourhood metric. Prints Markdown tables on
//! stdout; docs/experiments/synthetic-study.md holds them with a reading:
//!
//!     cargo run --release -p causalnav-core --example synthetic_study > tables.md
use causalnav_core::estimate::synthetic::{Logging, SyntheticModel, SyntheticSpec};
use causalnav_core::estimate::{EstimatorKind, EstimatorSettings, MomentEstimator, MomentField};
use causalnav_core::QueryPoints;
use std::sync::Arc;
use std::time::Instant;

const KINDS: [EstimatorKind; 3] = [
    EstimatorKind::Regression,
    EstimatorKind::Ipw,
    EstimatorKind::Dr,
];
const POINTS: usize = 1000;
const SEEDS: [u64; 2] = [11, 12];
/// Dataset sizes of the size tables.
const SIZES: [usize; 4] = [20_000, 50_000, 100_000, 200_000];

/// How the friction feature enters the metric: its scale as a multiple of its standard
/// deviation (the default is 1), or left out.
#[derive(Clone, Copy)]
enum FrictionWeight {
    Scale(f64),
    Excluded,
}

impl FrictionWeight {
    fn label(self) -> String {
        match self {
            FrictionWeight::Scale(f) => format!("scale {f} sd"),
            FrictionWeight::Excluded => "excluded".into(),
        }
    }
}

/// The friction weights both metric tables compare.
const WEIGHTS: [FrictionWeight; 4] = [
    FrictionWeight::Scale(0.25),
    FrictionWeight::Scale(1.0),
    FrictionWeight::Scale(4.0),
    FrictionWeight::Excluded,
];

/// Forward-shift errors of one estimator over the pairs every estimator defines without a
/// fallback: per-action mean error (bias), and squared errors.
#[derive(Default, Clone)]
struct Errors {
    per_action: Vec<(f64, usize)>,
    sq: f64,
    n: usize,
}

impl Errors {
    /// RMS over actions of the per-action mean errors.
    fn bias(&self) -> f64 {
        let used: Vec<f64> = self
            .per_action
            .iter()
            .filter(|(_, c)| *c > 0)
            .map(|(s, c)| s / *c as f64)
            .collect();
        (used.iter().map(|b| b * b).sum::<f64>() / used.len().max(1) as f64).sqrt()
    }

    fn rmse(&self) -> f64 {
        (self.sq / self.n.max(1) as f64).sqrt()
    }
}

fn settings(kind: EstimatorKind, weight: FrictionWeight, sd: &[f64; 3]) -> EstimatorSettings {
    let mut s = EstimatorSettings {
        estimator: kind,
        // Body-frame moments are heading-invariant here (§3.2).
        exclude: vec!["heading".into()],
        ..Default::default()
    };
    match weight {
        FrictionWeight::Scale(f) => s.scale = Some(vec![sd[0], sd[1], 1.0, f * sd[2]]),
        FrictionWeight::Excluded => s.exclude.push("friction".into()),
    }
    s
}

/// Standard deviations of x, y and friction over the dataset.
fn spreads(data: &causalnav_core::estimate::Dataset) -> [f64; 3] {
    let sd = |f: &dyn Fn(usize) -> f64| {
        let n = data.len as f64;
        let mean = (0..data.len).map(f).sum::<f64>() / n;
        ((0..data.len).map(|i| (f(i) - mean).powi(2)).sum::<f64>() / n).sqrt()
    };
    [
        sd(&|i| data.state_row(i)[0]),
        sd(&|i| data.state_row(i)[1]),
        sd(&|i| data.feature_row(i)[0]),
    ]
}

/// One configuration over every seed: the three estimators' errors and IPW's defined share,
/// at query points whose friction is below `max_friction`.
fn run(
    transitions: usize,
    strength: f64,
    weight: FrictionWeight,
    max_friction: f64,
) -> ([Errors; 3], f64, f64) {
    let mut errs: [Errors; 3] = Default::default();
    let (mut defined, mut pairs) = (0usize, 0usize);
    let t0 = Instant::now();
    for seed in SEEDS {
        let synth = SyntheticSpec {
            transitions,
            logging: Logging::Confounded { strength },
            ..SyntheticSpec::reference(seed)
        }
        .generate()
        .expect("synthetic data is valid by construction");
        let model: SyntheticModel = synth.model.clone();
        let sd = spreads(&synth.dataset);
        let data = Arc::new(synth.dataset);
        let candidates = model.query_points(20 * POINTS, 2.0, seed ^ 0xfeed);
        let kept: Vec<f64> = candidates
            .as_flat()
            .chunks_exact(4)
            .filter(|p| p[3] < max_friction)
            .take(POINTS)
            .flatten()
            .copied()
            .collect();
        let points = QueryPoints::from_flat(kept, 3, 1).expect("generated points are valid");
        let fields: Vec<MomentField> = KINDS
            .iter()
            .map(|&k| {
                let valid = settings(k, weight, &sd)
                    .validate(&data.schema)
                    .expect("valid settings");
                MomentEstimator::new(Arc::clone(&data), valid)
                    .expect("estimator builds")
                    .field(&points)
                    .expect("field")
            })
            .collect();
        let a_count = fields[0].actions;
        for e in errs.iter_mut() {
            e.per_action.resize(a_count, (0.0, 0));
        }
        for (u, point) in points.as_flat().chunks_exact(4).enumerate() {
            for a in 0..a_count {
                pairs += 1;
                let ok = |f: &MomentField| {
                    let d = f.diagnostics(u, a);
                    d.defined && !d.fallback
                };
                if !ok(&fields[1]) {
                    continue;
                }
                defined += 1;
                if !fields.iter().all(ok) {
                    continue;
                }
                let truth = model.mean_shift(point[3], a)[0];
                for (e, f) in errs.iter_mut().zip(&fields) {
                    let err = f.mu(u, a)[0] - truth;
                    e.per_action[a].0 += err;
                    e.per_action[a].1 += 1;
                    e.sq += err * err;
                    e.n += 1;
                }
            }
        }
    }
    (
        errs,
        defined as f64 / pairs as f64,
        t0.elapsed().as_secs_f64(),
    )
}

type Row = (String, usize, f64, FrictionWeight, f64);

fn table(title: &str, column: &str, rows: Vec<Row>) {
    println!("### {title}\n");
    println!(
        "| {column} | bias RG | bias IPW | bias DR | RMSE RG | RMSE IPW | RMSE DR | IPW defined | pairs compared |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (label, n, strength, weight, max_friction) in rows {
        let (e, share, secs) = run(n, strength, weight, max_friction);
        println!(
            "| {label} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.0}% | {} |",
            e[0].bias(),
            e[1].bias(),
            e[2].bias(),
            e[0].rmse(),
            e[1].rmse(),
            e[2].rmse(),
            100.0 * share,
            e[0].n
        );
        eprintln!("{title}: {label} in {secs:.1} s");
    }
    println!();
}

fn main() {
    let t0 = Instant::now();
    println!(
        "<!-- written by `cargo run --release -p causalnav-core --example synthetic_study` -->\n"
    );
    println!(
        "Forward-shift error (m per 0.5 s step) against the true mean at each query point; \
         {POINTS} points (uniform, or the first {POINTS} below a friction bound) × 25 actions \
         × seeds {SEEDS:?}; bias = RMS over actions of the mean \
         error per action; only pairs that all three estimators define without a DR fallback \
         are compared. Defaults otherwise (k = 64, k_reg = 16, estimated propensity on the \
         feature, Hájek), heading left out of the metric.\n"
    );
    let reference = FrictionWeight::Scale(1.0);
    table(
        "Dataset size (confounding slope 6, friction at its standard deviation)",
        "transitions",
        SIZES
            .iter()
            .map(|&n| (format!("{}k", n / 1000), n, 6.0, reference, 1.0))
            .collect(),
    );
    table(
        "Confounding strength (100k transitions)",
        "logging slope",
        [0.0, 3.0, 6.0, 12.0]
            .iter()
            .map(|&s| (format!("{s}"), 100_000, s, reference, 1.0))
            .collect(),
    );
    table(
        "How strongly the confounder enters the metric (100k transitions, slope 6)",
        "friction in the metric",
        WEIGHTS
            .iter()
            .map(|&w| (w.label(), 100_000, 6.0, w, 1.0))
            .collect(),
    );
    table(
        "Where the confounding bites: query points with friction below 0.3, slope 12",
        "transitions",
        SIZES
            .iter()
            .map(|&n| (format!("{}k", n / 1000), n, 12.0, reference, 0.3))
            .collect(),
    );
    table(
        "Friction below 0.3, slope 12, 100k transitions, by the confounder's weight",
        "friction in the metric",
        WEIGHTS
            .iter()
            .map(|&w| (w.label(), 100_000, 12.0, w, 0.3))
            .collect(),
    );
    eprintln!("total {:.0} s", t0.elapsed().as_secs_f64());
}
