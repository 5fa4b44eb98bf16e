//! The query of a chain policy (docs/design.md §4.8): the same Q the planner maximised, at the
//! query state. The moments there are interpolated from the nearest supporting states in
//! u-space (as collocation queries do), each action's k-step transition is built exactly as in
//! planning, and V is read at its sigma points by the monotone interpolation. At a supporting
//! state with its own feature the neighbour weights collapse onto that state, so the answer is
//! the planned action.
use super::{ActionAnswer, ChainEngine, EvaluationBody, Policy};
use crate::estimate::neighbours::{Neighbour, QueryScratch as IndexScratch};
use crate::plan::error::QueryError;
use crate::plan::pessimism::PairStatus;
use crate::plan::reward::CompiledReward;
use crate::plan::transition::{Moments, Nodes, Start, TransitionScratch};

/// Per-thread buffers of a chain query.
#[derive(Debug, Default)]
pub(super) struct ChainQueryScratch {
    index: IndexScratch,
    neighbours: Vec<Neighbour>,
    q: Vec<f64>,
    weights: Vec<(usize, f64)>,
    rewards: Vec<f64>,
    transition: TransitionScratch,
}

pub(super) fn query(
    p: &Policy,
    e: &ChainEngine,
    state: &[f64],
    feature: &[f64],
    s: &mut ChainQueryScratch,
) -> Result<ActionAnswer, QueryError> {
    let EvaluationBody::Chain {
        values, terminal, ..
    } = &p.body.evaluation
    else {
        return Err(QueryError::NoAvailableAction);
    };
    let chain = &e.chain;
    let (d, a) = (chain.d, chain.a);
    let body = &p.body;
    let located = chain.locate(state, &mut s.transition.locate);
    s.weights.clear();
    let nearest = match located {
        // Without features, the start's moments are the monotone interpolant of the nodes'
        // (the rule of every later path step); it is the node itself at a node.
        Some(foot) if chain.dc == 0 => {
            s.weights.extend(foot.iter());
            foot.dominant()
        }
        // With features (or outside the support), the nearest states in u-space, as a
        // collocation query interpolates them.
        _ => {
            s.q.clear();
            s.q.extend(super::uspace_state(state, &body.angle, &chain.spacing));
            s.q.extend(feature.iter().zip(&body.feature_scales).map(|(c, k)| c / k));
            let kn = p.settings.interpolation_neighbours.min(p.len());
            e.index.knn(&s.q, kn, &mut s.index, &mut s.neighbours);
            let nearest = s
                .neighbours
                .first()
                .copied()
                .ok_or(QueryError::NoAvailableAction)?;
            if nearest.dist2 < 1e-24 {
                s.weights.push((nearest.item as usize, 1.0));
            } else {
                // Inverse-squared-distance weights reproduce the nodes' moments at the nodes.
                s.weights.extend(
                    s.neighbours
                        .iter()
                        .map(|n| (n.item as usize, 1.0 / n.dist2)),
                );
            }
            nearest.item as usize
        }
    };
    s.rewards.clear();
    s.rewards.resize(a, f64::NAN);
    match &p.reward {
        CompiledReward::Logged => {
            for (act, r) in s.rewards.iter_mut().enumerate() {
                let (mut sw, mut sr) = (0.0, 0.0);
                for &(j, w) in &s.weights {
                    let v = body.reward_at_support[j * a + act];
                    if v.is_finite() {
                        sw += w;
                        sr += w * v;
                    }
                }
                if sw > 0.0 {
                    *r = sr / sw;
                }
            }
        }
        cr => cr
            .evaluate(state, feature, &p.params, &mut s.rewards)
            .map_err(|(action, reason)| QueryError::Reward { action, reason })?,
    }
    let nodes = Nodes {
        support: &body.support,
        feature: &body.support_feature,
        moments: &body.moments,
        status: &body.status,
        reward: &body.reward_at_support,
        terminal,
        failure: body.failure.as_ref().map(|f| f.probability.as_slice()),
    };
    let gamma = chain.gamma;
    let mut q_values = vec![f64::NAN; a];
    // Known actions dominate unknown ones, as in planning (see the `pessimism` module).
    let mut best: [Option<(usize, f64)>; 2] = [None, None];
    for act in 0..a {
        let status = body.status[nearest * a + act];
        let q = match status {
            PairStatus::Unavailable => continue,
            PairStatus::Unknown => {
                let (kappa, v_halt) = p.halt.unwrap_or((0.0, 0.0));
                let r = s.rewards[act];
                (if r.is_finite() { r } else { -kappa }) + gamma * v_halt
            }
            PairStatus::Known => {
                if !s.rewards[act].is_finite() {
                    continue;
                }
                let mut mix = Moments::default();
                if !chain.mixture(&nodes, s.weights.iter().copied(), act, state, &mut mix) {
                    continue;
                }
                let start = Start {
                    state,
                    mu: &mix.mu[..d],
                    sigma: &mix.sigma[..d * d],
                    reward: s.rewards[act],
                    failure: mix.failure,
                };
                let sum = chain
                    .transition(&nodes, &start, act, false, &mut s.transition)
                    .map_err(|reason| QueryError::Reward {
                        action: act,
                        reason,
                    })?;
                sum.q(&s.transition.entries, values)
            }
        };
        q_values[act] = q;
        let slot = usize::from(status == PairStatus::Unknown);
        if best[slot].is_none_or(|(_, bq)| q > bq) {
            best[slot] = Some((act, q));
        }
    }
    let (action, _) = best[0].or(best[1]).ok_or(QueryError::NoAvailableAction)?;
    let value = located.map_or(chain.out_value, |f| f.apply(values));
    let out_of_support =
        located.is_none() || body.status[nearest * a + action] == PairStatus::Unknown;
    Ok(ActionAnswer {
        action,
        value,
        q_values,
        out_of_support,
    })
}
