//! State shifts in world or body frame, and the rotations between them (docs/design.md §3.1).
use super::dataset::Dataset;
use super::field::ShiftFrame;
use super::schema::PoseIndex;
pub use crate::angle::wrap_angle;

/// Write the shift `s_next − s` of one transition into `out` (§3.1).
///
/// Angle dimensions are wrapped. In body frame the (x, y) slots hold the forward and lateral
/// components in the robot frame at `s`, and the heading slot holds Δheading; the slots keep
/// the state's order so that μ and σ index like the state.
pub fn shift_into(
    s: &[f64],
    s_next: &[f64],
    angle: &[bool],
    frame: ShiftFrame,
    pose: Option<PoseIndex>,
    out: &mut [f64],
) {
    for (((o, &a), &b), &is_angle) in out.iter_mut().zip(s).zip(s_next).zip(angle) {
        let d = b - a;
        *o = if is_angle { wrap_angle(d) } else { d };
    }
    if let (ShiftFrame::Body, Some(p)) = (frame, pose) {
        let (sin, cos) = s[p.heading].sin_cos();
        let (dx, dy) = (out[p.x], out[p.y]);
        out[p.x] = cos * dx + sin * dy;
        out[p.y] = -sin * dx + cos * dy;
    }
}

/// All shifts of a dataset, `len × state_dim`, in `frame` (§3.1).
pub fn dataset_shifts(data: &Dataset, frame: ShiftFrame) -> Vec<f64> {
    let d = data.state_dim();
    let angle = data.schema.angle_mask();
    let pose = data.schema.pose_index();
    let mut out = vec![0.0; data.len * d];
    for (i, row) in out.chunks_exact_mut(d).enumerate() {
        shift_into(
            data.state_row(i),
            data.next_state_row(i),
            &angle,
            frame,
            pose,
            row,
        );
    }
    out
}

/// Rotate a body-frame first moment to world frame in place: `μ_w = R(heading) μ_b` (§3.1).
///
/// Only the (x, y) slots of the pose change; Δheading and other dimensions are untouched.
pub fn rotate_mu_to_world(mu: &mut [f64], pose: PoseIndex, heading: f64) {
    rotate_mu(mu, pose, heading);
}

/// Rotate a world-frame first moment into the body frame at `heading` (the inverse of
/// [`rotate_mu_to_world`]).
pub fn rotate_mu_to_body(mu: &mut [f64], pose: PoseIndex, heading: f64) {
    rotate_mu(mu, pose, -heading);
}

/// Rotate a body-frame raw second moment (row-major d×d) to world frame in place:
/// `σ_w = R σ_b Rᵀ` about the heading (§3.1).
pub fn rotate_sigma_to_world(sigma: &mut [f64], dim: usize, pose: PoseIndex, heading: f64) {
    rotate_sigma(sigma, dim, pose, heading);
}

/// Rotate a world-frame raw second moment into the body frame at `heading` (the inverse of
/// [`rotate_sigma_to_world`]).
pub fn rotate_sigma_to_body(sigma: &mut [f64], dim: usize, pose: PoseIndex, heading: f64) {
    rotate_sigma(sigma, dim, pose, -heading);
}

fn rotate_mu(mu: &mut [f64], p: PoseIndex, angle: f64) {
    let (sin, cos) = angle.sin_cos();
    let (a, b) = (mu[p.x], mu[p.y]);
    mu[p.x] = cos * a - sin * b;
    mu[p.y] = sin * a + cos * b;
}

fn rotate_sigma(sigma: &mut [f64], d: usize, p: PoseIndex, angle: f64) {
    let (sin, cos) = angle.sin_cos();
    // R σ: rows x and y mix.
    for c in 0..d {
        let (a, b) = (sigma[p.x * d + c], sigma[p.y * d + c]);
        sigma[p.x * d + c] = cos * a - sin * b;
        sigma[p.y * d + c] = sin * a + cos * b;
    }
    // (R σ) Rᵀ: columns x and y mix.
    for r in 0..d {
        let (a, b) = (sigma[r * d + p.x], sigma[r * d + p.y]);
        sigma[r * d + p.x] = cos * a - sin * b;
        sigma[r * d + p.y] = sin * a + cos * b;
    }
}
