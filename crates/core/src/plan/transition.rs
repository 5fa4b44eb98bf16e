//! One transition of the chain (docs/design.md §4.8): hold action a for k control steps along
//! the mean path, match the first two moments of the k-step shift with 2d sigma points, and
//! spread each sigma point onto the supporting states with the monotone interpolation of
//! [`super::locate`]. The result is one sparse, sub-stochastic row of P_a plus the mass that
//! leaves for an absorbing column (goal, out) with a fixed value.
use super::kernel::{dispatch_dim, wrap_angle, MAX_DIM};
use super::locate::{Foot, LocateScratch, SupportLocator};
use super::pessimism::PairStatus;
use super::reward::CompiledReward;
use crate::estimate::{MomentField, PoseIndex, ShiftFrame};

/// The supporting states' data a transition reads (borrowed from the problem or the policy).
#[derive(Clone, Copy)]
pub(crate) struct Nodes<'a> {
    /// Supporting states, N × d.
    pub support: &'a [f64],
    /// Their features, N × dc.
    pub feature: &'a [f64],
    /// The moment field at them, in its own frame.
    pub moments: &'a MomentField,
    /// Pair status, N × A.
    pub status: &'a [PairStatus],
    /// R(s_i, a) (computed or logged), N × A; NaN where undefined.
    pub reward: &'a [f64],
    /// Fixed values of terminal supporting states.
    pub terminal: &'a [Option<f64>],
    /// Probability that one control step fails, N × A (docs/design.md §3.6); `None` = never.
    pub failure: Option<&'a [f64]>,
}

/// The chain's fixed parts: geometry, hold rule, reward and absorbing values.
#[derive(Debug)]
pub(crate) struct Chain {
    pub d: usize,
    pub dc: usize,
    pub a: usize,
    pub angle: Vec<bool>,
    pub pose: Option<PoseIndex>,
    pub frame: ShiftFrame,
    pub gamma: f64,
    pub max_hold: usize,
    /// Support spacing per dimension (the hold rule's unit).
    pub spacing: Vec<f64>,
    pub locator: SupportLocator,
    pub reward: CompiledReward,
    pub params: Vec<Vec<f64>>,
    /// Value of the absorbing "out" column.
    pub out_value: f64,
    /// Value of the absorbing "failure" column (docs/design.md §4.8).
    pub failure_value: f64,
    /// Per dimension, the support's bounds a point is projected onto (`chain.clamp`); an
    /// unclamped dimension has (−∞, ∞).
    pub clamp: [[f64; 2]; MAX_DIM],
}

/// The support's bounds on each dimension flagged in `flags` (`chain.clamp`), (−∞, ∞) on the
/// others.
pub(crate) fn clamp_bounds(support: &[f64], d: usize, flags: &[bool]) -> [[f64; 2]; MAX_DIM] {
    let mut bounds = [[f64::NEG_INFINITY, f64::INFINITY]; MAX_DIM];
    for (k, _) in flags.iter().enumerate().filter(|(_, &c)| c) {
        let column = support.iter().skip(k).step_by(d.max(1));
        bounds[k] = column.fold([f64::INFINITY, f64::NEG_INFINITY], |b, &x| {
            [b[0].min(x), b[1].max(x)]
        });
    }
    bounds
}

/// Start of a transition: the state, world-frame moments and the reward there (the start's
/// feature enters through that reward; later steps read the nodes' features).
pub(crate) struct Start<'x> {
    pub state: &'x [f64],
    pub mu: &'x [f64],
    pub sigma: &'x [f64],
    pub reward: f64,
    /// Probability that the first control step fails.
    pub failure: f64,
}

/// The scalar parts of a transition; its node entries are in the scratch's `entries`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Summary {
    /// `Σ_{j<k} γ^j q_j R(m_j, a) + V_fail Σ_{j<k} γ^{j+1} q_j p_j`, with q_j the probability
    /// of surviving the first j steps and p_j that of failing step j (§4.8, failures).
    pub reward: f64,
    /// `γ^k`.
    pub discount: f64,
    /// `Σ` over absorbed sigma-point mass of weight × the column's value (goal, out).
    pub fixed: f64,
    /// Sigma-point mass that left the support.
    pub out_mass: f64,
    /// Probability of a failure during the hold, `1 − q_k`.
    pub failure_mass: f64,
    /// Control steps held.
    pub hold: u32,
    /// Smallest and largest per-step reward the path used (for the attainable bounds).
    pub reward_range: (f64, f64),
}

impl Summary {
    /// `Q = R^k + γ^k (P_a V + fixed)` with the node entries `entries`.
    pub fn q(&self, entries: &[(u32, f64)], v: &[f64]) -> f64 {
        let pv: f64 = entries.iter().map(|&(j, w)| w * v[j as usize]).sum();
        self.reward + self.discount * (pv + self.fixed)
    }
}

/// Per-thread buffers of [`Chain::transition`].
#[derive(Debug, Default)]
pub(crate) struct TransitionScratch {
    pub locate: LocateScratch,
    pub entries: Vec<(u32, f64)>,
    /// The moments of the current path step.
    pub moments: Moments,
    feature: Vec<f64>,
}

/// A moment mixture: `(μ, σ)` in world frame, symmetrised, and the failure probability.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Moments {
    pub mu: [f64; MAX_DIM],
    pub sigma: [f64; MAX_DIM * MAX_DIM],
    pub failure: f64,
}

/// Rotate (μ, σ) from body to world frame at `heading` (docs/design.md §3.1).
fn rotate(m: &mut Moments, d: usize, pose: PoseIndex, heading: f64) {
    super::frames::body_to_world(&mut m.mu[..d], &mut m.sigma[..d * d], d, pose, heading);
}

impl Default for Moments {
    fn default() -> Self {
        Self {
            mu: [0.0; MAX_DIM],
            sigma: [0.0; MAX_DIM * MAX_DIM],
            failure: 0.0,
        }
    }
}

impl Chain {
    /// The chain of a prepared problem: locator and spacing from the supporting states, the out
    /// value from the settings (default: the lowest attainable value, §4.8).
    pub fn for_problem(
        problem: &super::problem::PlanProblem,
        settings: &super::settings::ValidPlannerSettings,
        prep: &super::problem::PreparedProblem,
    ) -> Result<Self, super::error::PlanError> {
        let d = prep.d;
        if let Some(h) = &settings.chain.spacing {
            if h.len() != d {
                return Err(super::error::PlanError::ShapeMismatch {
                    field: "chain.spacing",
                    expected: d,
                    got: h.len(),
                });
            }
        }
        if !settings.chain.clamp.is_empty() && settings.chain.clamp.len() != d {
            return Err(super::error::PlanError::ShapeMismatch {
                field: "chain.clamp",
                expected: d,
                got: settings.chain.clamp.len(),
            });
        }
        let (locator, spacing) = SupportLocator::new(
            &problem.support,
            d,
            &problem.angle,
            settings.chain.spacing.as_deref(),
        )
        .map_err(super::error::PlanError::Support)?;
        let out_value = match settings.chain.out_value {
            Some(v) => v,
            None => {
                let lo = super::policy_iteration::ValueBounds::of(prep).lo;
                if lo.is_finite() {
                    lo
                } else {
                    0.0
                }
            }
        };
        let failure_value = settings.chain.failure_value.unwrap_or(out_value);
        Ok(Self {
            d,
            dc: prep.dc,
            a: prep.a,
            angle: problem.angle.clone(),
            pose: problem.pose,
            frame: problem.moments.frame,
            gamma: prep.gamma,
            max_hold: settings.chain.max_hold,
            spacing,
            locator,
            reward: prep.compiled_reward.clone(),
            params: problem.actions.iter().map(|x| x.params.clone()).collect(),
            out_value,
            failure_value,
            clamp: clamp_bounds(&problem.support, d, &settings.chain.clamp),
        })
    }

    /// Project `x` onto the clamped faces of the support's box (`chain.clamp`).
    fn clamp_point(&self, x: &mut [f64]) {
        for (v, b) in x.iter_mut().zip(&self.clamp) {
            *v = v.clamp(b[0], b[1]);
        }
    }

    /// The weighted mixture of the nodes' moments of action `act` over the known pairs among
    /// `weights`, in world frame at `heading_state` (symmetrised); `None` if none is known.
    /// A mixture of raw moments is the moment pair of the mixture distribution, so its central
    /// covariance stays positive semidefinite.
    pub fn mixture(
        &self,
        nodes: &Nodes<'_>,
        weights: impl Iterator<Item = (usize, f64)>,
        act: usize,
        heading_state: &[f64],
        m: &mut Moments,
    ) -> bool {
        dispatch_dim!(
            self.d,
            mixture_d(self, nodes, weights, act, heading_state, m)
        )
    }

    /// Interpolation weights of `x`; `None` outside the support.
    pub fn locate(&self, x: &[f64], scratch: &mut LocateScratch) -> Option<Foot> {
        self.locator.locate(x, &self.angle, scratch)
    }

    /// The hold k = clip(⌈1/r⌉, 1, k_max), r = max_d |μ_d| / h_d (one step in spacings).
    pub fn hold(&self, mu: &[f64]) -> usize {
        let r = mu
            .iter()
            .zip(&self.spacing)
            .map(|(m, h)| m.abs() / h)
            .fold(0.0, f64::max);
        if r > 0.0 {
            ((1.0 / r).ceil().min(self.max_hold as f64) as usize).max(1)
        } else {
            self.max_hold
        }
    }

    /// The transition of action `act` from `start`: node entries into `scratch.entries`, the
    /// rest returned. With `merge` the entries are sorted by node and repeated nodes added up
    /// (a stored row); without, they are only good for `Summary::q`. `Err` names a reward that
    /// failed.
    pub fn transition(
        &self,
        nodes: &Nodes<'_>,
        start: &Start<'_>,
        act: usize,
        merge: bool,
        scratch: &mut TransitionScratch,
    ) -> Result<Summary, String> {
        dispatch_dim!(
            self.d,
            transition_d(self, nodes, start, act, merge, scratch)
        )
    }
}

/// [`Chain::mixture`] for `D` state dimensions.
#[inline]
fn mixture_d<const D: usize>(
    c: &Chain,
    nodes: &Nodes<'_>,
    weights: impl Iterator<Item = (usize, f64)>,
    act: usize,
    heading_state: &[f64],
    m: &mut Moments,
) -> bool {
    let (d, a) = (D, c.a);
    let (mut mu, mut sigma) = ([0.0; D], [[0.0; D]; D]);
    let (mut sw, mut failure) = (0.0, 0.0);
    for (j, w) in weights {
        if nodes.status[j * a + act] != PairStatus::Known {
            continue;
        }
        sw += w;
        if let Some(f) = nodes.failure {
            failure += w * f[j * a + act];
        }
        let (nm, ns) = (nodes.moments.mu(j, act), nodes.moments.sigma(j, act));
        for r in 0..D {
            mu[r] += w * nm[r];
            for k in 0..D {
                sigma[r][k] += w * ns[r * D + k];
            }
        }
    }
    if !(sw > 0.0) {
        return false;
    }
    let inv = 1.0 / sw;
    m.failure = failure * inv;
    for r in 0..D {
        m.mu[r] = mu[r] * inv;
        for k in 0..D {
            m.sigma[r * D + k] = sigma[r][k] * inv;
        }
    }
    if let (ShiftFrame::Body, Some(pose)) = (c.frame, c.pose) {
        rotate(m, d, pose, heading_state[pose.heading]);
    }
    for r in 0..D {
        for k in r + 1..D {
            let s = 0.5 * (m.sigma[r * D + k] + m.sigma[k * D + r]);
            m.sigma[r * D + k] = s;
            m.sigma[k * D + r] = s;
        }
    }
    true
}

/// [`Chain::transition`] for `D` state dimensions (fixed, so the small loops unroll).
fn transition_d<const D: usize>(
    c: &Chain,
    nodes: &Nodes<'_>,
    start: &Start<'_>,
    act: usize,
    merge: bool,
    scratch: &mut TransitionScratch,
) -> Result<Summary, String> {
    let d = D;
    let mut m = [0.0; MAX_DIM];
    m[..d].copy_from_slice(start.state);
    let mix = &mut scratch.moments;
    mix.mu[..d].copy_from_slice(start.mu);
    mix.sigma[..d * d].copy_from_slice(start.sigma);
    mix.failure = start.failure;
    let mut cov = [[0.0f64; MAX_DIM]; MAX_DIM];
    let k = c.hold(&mix.mu[..d]);
    let mut reward_sum = 0.0;
    // q_j, the probability of surviving the first j steps, and Σ γ^{j+1} q_j p_j.
    let (mut survive, mut failed) = (1.0, 0.0);
    let mut discount = 1.0;
    let mut reward = start.reward;
    let mut held = 0u32;
    let mut reward_range = (f64::INFINITY, f64::NEG_INFINITY);
    let body = c.frame == ShiftFrame::Body && c.pose.is_some();
    for j in 0..k {
        if j > 0 {
            // Moments, feature and reward at the mean m_j, interpolated from the nodes;
            // the path stops at a terminal set (goal, outside, a terminal node).
            if c.reward.in_goal(&m[..d]) {
                break;
            }
            let mut foot = Foot::empty();
            if !c
                .locator
                .locate_d::<D>(&m[..d], &c.angle, &mut scratch.locate, &mut foot)
            {
                break;
            }
            if nodes.terminal[foot.dominant()].is_some() {
                break;
            }
            if !mixture_d::<D>(c, nodes, foot.iter(), act, &m[..d], mix) {
                break;
            }
            scratch.feature.clear();
            scratch.feature.resize(c.dc, 0.0);
            for (n, w) in foot.iter() {
                for (f, v) in scratch
                    .feature
                    .iter_mut()
                    .zip(&nodes.feature[n * c.dc..(n + 1) * c.dc])
                {
                    *f += w * v;
                }
            }
            reward = match c
                .reward
                .evaluate_one(&m[..d], &scratch.feature, &c.params[act])?
            {
                Some(r) => r,
                None => {
                    let (mut sw, mut sr) = (0.0, 0.0);
                    for (n, w) in foot.iter() {
                        let r = nodes.reward[n * c.a + act];
                        if r.is_finite() {
                            sw += w;
                            sr += w * r;
                        }
                    }
                    if !(sw > 0.0) {
                        break;
                    }
                    sr / sw
                }
            };
        }
        reward_sum += discount * survive * reward;
        failed += discount * c.gamma * survive * mix.failure;
        survive *= 1.0 - mix.failure;
        reward_range = (reward_range.0.min(reward), reward_range.1.max(reward));
        // C ← F C Fᵀ + (σ − μμᵀ): F = I, plus the heading column of the rotation's
        // derivative for body-frame moments (∂μ_w/∂θ = (−μ_y, μ_x) in the x, y rows).
        if let (true, Some(p)) = (body, c.pose) {
            // F = I + u e_hᵀ, u = (−μ_y, μ_x) in the x, y rows, so with g = C e_h:
            // F C Fᵀ = C + u gᵀ + g uᵀ + c_hh u uᵀ.
            let mut u = [0.0; MAX_DIM];
            u[p.x] = -mix.mu[p.y];
            u[p.y] = mix.mu[p.x];
            let g: [f64; MAX_DIM] = std::array::from_fn(|r| cov[r][p.heading]);
            let chh = cov[p.heading][p.heading];
            for r in 0..d {
                for c in 0..d {
                    cov[r][c] += u[r] * g[c] + g[r] * u[c] + chh * u[r] * u[c];
                }
            }
        }
        for r in 0..d {
            for c in 0..d {
                cov[r][c] += mix.sigma[r * d + c] - mix.mu[r] * mix.mu[c];
            }
        }
        for r in 0..d {
            m[r] += mix.mu[r];
            if c.angle[r] {
                m[r] = wrap_angle(m[r]);
            }
        }
        c.clamp_point(&mut m[..d]);
        discount *= c.gamma;
        held += 1;
    }
    // Sigma points m ± √d L e_c, weight 1/(2d): they reproduce the mean and covariance.
    let l = psd_sqrt(&cov, d);
    let mut fixed = 0.0;
    let mut out_mass = 0.0;
    scratch.entries.clear();
    let spread = (0..d).any(|c| (0..d).any(|r| l[r][c] != 0.0));
    let count = if spread { 2 * d } else { 1 };
    let weight = 1.0 / count as f64;
    let scale = (d as f64).sqrt();
    for s in 0..count {
        let mut point = [0.0; D];
        point.copy_from_slice(&m[..D]);
        if spread {
            let (col, sign) = (s / 2, if s % 2 == 0 { 1.0 } else { -1.0 });
            for r in 0..D {
                point[r] += sign * scale * l[r][col];
            }
        }
        c.clamp_point(&mut point);
        // The mass that survived the hold is spread; what failed went to the failure column.
        let weight = weight * survive;
        if c.reward.in_goal(&point) {
            fixed += weight * c.reward.goal_value().unwrap_or(0.0);
            continue;
        }
        let mut foot = Foot::empty();
        if c.locator
            .locate_d::<D>(&point, &c.angle, &mut scratch.locate, &mut foot)
        {
            for (n, w) in foot.iter() {
                scratch.entries.push((n as u32, weight * w));
            }
        } else {
            fixed += weight * c.out_value;
            out_mass += weight;
        }
    }
    if merge {
        merge_entries(&mut scratch.entries);
    }
    if failed > 0.0 {
        reward_sum += failed * c.failure_value;
    }
    Ok(Summary {
        reward: reward_sum,
        discount,
        fixed,
        out_mass,
        failure_mass: 1.0 - survive,
        hold: held,
        reward_range,
    })
}

/// Sort by node and add up the weights of repeated nodes.
fn merge_entries(e: &mut Vec<(u32, f64)>) {
    e.sort_unstable_by_key(|x| x.0);
    let mut w = 0;
    for r in 0..e.len() {
        if w > 0 && e[w - 1].0 == e[r].0 {
            e[w - 1].1 += e[r].1;
        } else {
            e[w] = e[r];
            w += 1;
        }
    }
    e.truncate(w);
}

/// A square root L (C = L Lᵀ) of the symmetric matrix C with negative eigenvalues clipped to 0:
/// Cholesky with zero columns for null pivots, or an eigendecomposition when C is indefinite.
pub(crate) fn psd_sqrt(c: &[[f64; MAX_DIM]; MAX_DIM], d: usize) -> [[f64; MAX_DIM]; MAX_DIM] {
    let mut l = [[0.0f64; MAX_DIM]; MAX_DIM];
    let scale = (0..d).map(|k| c[k][k].abs()).fold(0.0, f64::max);
    if !(scale > 0.0) {
        return l;
    }
    let tiny = 1e-13 * scale;
    for j in 0..d {
        let mut s = c[j][j];
        for k in 0..j {
            s -= l[j][k] * l[j][k];
        }
        if s < -1e-9 * scale {
            return eigen_sqrt(c, d);
        }
        if s <= tiny {
            // A null direction: the rest of the column must vanish too, or C is indefinite.
            for i in j + 1..d {
                let mut r = c[i][j];
                for k in 0..j {
                    r -= l[i][k] * l[j][k];
                }
                if r.abs() > 1e-7 * scale {
                    return eigen_sqrt(c, d);
                }
            }
            continue;
        }
        let p = s.sqrt();
        l[j][j] = p;
        for i in j + 1..d {
            let mut r = c[i][j];
            for k in 0..j {
                r -= l[i][k] * l[j][k];
            }
            l[i][j] = r / p;
        }
    }
    l
}

fn eigen_sqrt(c: &[[f64; MAX_DIM]; MAX_DIM], d: usize) -> [[f64; MAX_DIM]; MAX_DIM] {
    let m = nalgebra::DMatrix::from_fn(d, d, |r, k| 0.5 * (c[r][k] + c[k][r]));
    let e = m.symmetric_eigen();
    let mut l = [[0.0f64; MAX_DIM]; MAX_DIM];
    for k in 0..d {
        let lam = e.eigenvalues[k].max(0.0).sqrt();
        for r in 0..d {
            l[r][k] = e.eigenvectors[(r, k)] * lam;
        }
    }
    l
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reconstruct(l: &[[f64; MAX_DIM]; MAX_DIM], d: usize) -> Vec<f64> {
        let mut out = vec![0.0; d * d];
        for r in 0..d {
            for c in 0..d {
                out[r * d + c] = (0..d).map(|k| l[r][k] * l[c][k]).sum();
            }
        }
        out
    }

    #[test]
    fn psd_square_roots_reconstruct_and_clip() {
        let mut c = [[0.0; MAX_DIM]; MAX_DIM];
        let v = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        for r in 0..3 {
            c[r][..3].copy_from_slice(&v[r]);
        }
        let back = reconstruct(&psd_sqrt(&c, 3), 3);
        for r in 0..3 {
            for k in 0..3 {
                assert!((back[r * 3 + k] - v[r][k]).abs() < 1e-12);
            }
        }
        // Rank one (a pure drift's outer product) is exact, with a null column.
        let mut c = [[0.0; MAX_DIM]; MAX_DIM];
        let u = [0.3, -0.2, 0.1];
        for r in 0..3 {
            for k in 0..3 {
                c[r][k] = u[r] * u[k];
            }
        }
        let back = reconstruct(&psd_sqrt(&c, 3), 3);
        for r in 0..3 {
            for k in 0..3 {
                assert!((back[r * 3 + k] - u[r] * u[k]).abs() < 1e-12);
            }
        }
        // Indefinite: the negative eigenvalue is clipped, the positive part kept.
        let mut c = [[0.0; MAX_DIM]; MAX_DIM];
        c[0][0] = 1.0;
        c[1][1] = -0.5;
        let back = reconstruct(&psd_sqrt(&c, 2), 2);
        assert!((back[0] - 1.0).abs() < 1e-12 && back[3].abs() < 1e-12);
    }

    #[test]
    fn merge_adds_repeated_nodes() {
        let mut e = vec![(3, 0.25), (1, 0.25), (3, 0.25), (0, 0.25)];
        merge_entries(&mut e);
        assert_eq!(e, vec![(0, 0.25), (1, 0.25), (3, 0.5)]);
    }
}
