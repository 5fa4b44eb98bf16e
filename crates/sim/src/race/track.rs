//! The elliptical race track: centreline geometry, track coordinates and the track band.
//!
//! The centreline is the ellipse `x²/a² + y²/b² = 1`, driven counter-clockwise. A point is
//! described in *track coordinates*: arc length `s` along the centreline (from the `+x` vertex,
//! in `[0, L)`), the signed lateral offset `d` along the outward normal, and the heading relative
//! to the centreline's tangent. The car is on the track while `|d| ≤ half_width`.
use std::f64::consts::TAU;

/// Number of parameter samples in the arc-length table (fine enough that linear interpolation
/// of the arc length is exact to well under a millimetre on a 30 m ellipse).
const ARC_TABLE: usize = 4096;
/// Number of coarse samples scanned before the Newton refinement of a projection.
const COARSE_SAMPLES: usize = 256;

pub use causalnav_core::angle::wrap_angle;

/// A point expressed relative to the centreline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackPoint {
    /// Ellipse parameter `t` of the nearest centreline point, in `[0, 2π)`.
    pub param: f64,
    /// Arc length of the nearest centreline point, in `[0, L)`.
    pub arc: f64,
    /// Signed distance from the centreline, positive outward.
    pub lateral: f64,
}

/// The elliptical track.
#[derive(Debug, Clone)]
pub struct EllipseTrack {
    a: f64,
    b: f64,
    half_width: f64,
    /// Cumulative arc length at `t = 2π k / ARC_TABLE`, with one extra entry (the lap length).
    arc_table: Vec<f64>,
    /// Centreline points used to seed projections.
    coarse: Vec<(f64, f64, f64)>,
}

impl EllipseTrack {
    /// An elliptical track with semi-axes `a ≥ b > half_width > 0` (the inner edge must not
    /// self-intersect, so `half_width` must stay below the smallest radius of curvature `b²/a`).
    pub fn new(a: f64, b: f64, half_width: f64) -> Result<Self, TrackError> {
        let finite = a.is_finite() && b.is_finite() && half_width.is_finite();
        if !finite || a < b || b <= 0.0 || half_width <= 0.0 || half_width >= b * b / a {
            return Err(TrackError::Geometry { a, b, half_width });
        }
        let mut arc_table = Vec::with_capacity(ARC_TABLE + 1);
        arc_table.push(0.0);
        let dt = TAU / ARC_TABLE as f64;
        let mut acc = 0.0;
        for k in 0..ARC_TABLE {
            // Simpson's rule on |E'(t)| over each table interval.
            let t0 = k as f64 * dt;
            let speed = |t: f64| (a * a * t.sin().powi(2) + b * b * t.cos().powi(2)).sqrt();
            acc += dt / 6.0 * (speed(t0) + 4.0 * speed(t0 + 0.5 * dt) + speed(t0 + dt));
            arc_table.push(acc);
        }
        let coarse = (0..COARSE_SAMPLES)
            .map(|k| {
                let t = TAU * k as f64 / COARSE_SAMPLES as f64;
                (t, a * t.cos(), b * t.sin())
            })
            .collect();
        Ok(Self {
            a,
            b,
            half_width,
            arc_table,
            coarse,
        })
    }

    /// Semi-major axis (along x).
    pub fn a(&self) -> f64 {
        self.a
    }

    /// Semi-minor axis (along y).
    pub fn b(&self) -> f64 {
        self.b
    }

    /// Half the track width: the car crashes when `|lateral| > half_width`.
    pub fn half_width(&self) -> f64 {
        self.half_width
    }

    /// Length of one lap of the centreline.
    pub fn lap_length(&self) -> f64 {
        self.arc_table[ARC_TABLE]
    }

    /// Arc length at ellipse parameter `t` (any real; wrapped to one lap).
    pub fn arc_at(&self, t: f64) -> f64 {
        let t = t.rem_euclid(TAU);
        let x = t / TAU * ARC_TABLE as f64;
        let k = (x.floor() as usize).min(ARC_TABLE - 1);
        let f = x - k as f64;
        self.arc_table[k] + f * (self.arc_table[k + 1] - self.arc_table[k])
    }

    /// Ellipse parameter at arc length `s` (wrapped to one lap).
    pub fn param_at(&self, s: f64) -> f64 {
        let s = s.rem_euclid(self.lap_length());
        // partition_point gives the first entry > s; the table is strictly increasing.
        let hi = self
            .arc_table
            .partition_point(|&v| v <= s)
            .clamp(1, ARC_TABLE);
        let lo = hi - 1;
        let span = self.arc_table[hi] - self.arc_table[lo];
        let f = if span > 0.0 {
            (s - self.arc_table[lo]) / span
        } else {
            0.0
        };
        (lo as f64 + f) * TAU / ARC_TABLE as f64
    }

    /// Centreline point at parameter `t`.
    pub fn centre(&self, t: f64) -> (f64, f64) {
        (self.a * t.cos(), self.b * t.sin())
    }

    /// Unit outward normal at parameter `t`.
    pub fn normal(&self, t: f64) -> (f64, f64) {
        let (nx, ny) = (self.b * t.cos(), self.a * t.sin());
        let n = nx.hypot(ny);
        (nx / n, ny / n)
    }

    /// Heading of the counter-clockwise tangent at parameter `t`.
    pub fn tangent_heading(&self, t: f64) -> f64 {
        (self.b * t.cos()).atan2(-self.a * t.sin())
    }

    /// Curvature of the centreline at parameter `t` (1 / radius).
    pub fn curvature(&self, t: f64) -> f64 {
        let (a, b) = (self.a, self.b);
        a * b / (a * a * t.sin().powi(2) + b * b * t.cos().powi(2)).powf(1.5)
    }

    /// Project a world point onto the centreline (nearest point).
    pub fn project(&self, x: f64, y: f64) -> TrackPoint {
        let mut t = 0.0;
        let mut best = f64::INFINITY;
        for &(tk, cx, cy) in &self.coarse {
            let d = (x - cx).powi(2) + (y - cy).powi(2);
            if d < best {
                best = d;
                t = tk;
            }
        }
        // Newton on g(t) = ½ d/dt |E(t) − p|²; the coarse seed lies within one sample of the
        // minimiser, where g' > 0 for points inside the band, so a few steps converge.
        let (a, b) = (self.a, self.b);
        let step_cap = TAU / COARSE_SAMPLES as f64;
        for _ in 0..6 {
            let (s, c) = t.sin_cos();
            let g = (b * b - a * a) * s * c + a * x * s - b * y * c;
            let dg = (b * b - a * a) * (c * c - s * s) + a * x * c + b * y * s;
            if dg <= 0.0 {
                break;
            }
            let step = (g / dg).clamp(-step_cap, step_cap);
            t -= step;
            if step.abs() < 1e-12 {
                break;
            }
        }
        let t = t.rem_euclid(TAU);
        let (cx, cy) = self.centre(t);
        let (nx, ny) = self.normal(t);
        TrackPoint {
            param: t,
            arc: self.arc_at(t),
            lateral: (x - cx) * nx + (y - cy) * ny,
        }
    }

    /// World pose of a point given in track coordinates (arc length, lateral offset, heading
    /// relative to the tangent).
    pub fn to_world(&self, arc: f64, lateral: f64, relative_heading: f64) -> [f64; 3] {
        let t = self.param_at(arc);
        let (cx, cy) = self.centre(t);
        let (nx, ny) = self.normal(t);
        [
            cx + lateral * nx,
            cy + lateral * ny,
            wrap_angle(self.tangent_heading(t) + relative_heading),
        ]
    }

    /// Heading of the car relative to the tangent at its nearest centreline point.
    pub fn relative_heading(&self, point: &TrackPoint, heading: f64) -> f64 {
        wrap_angle(heading - self.tangent_heading(point.param))
    }

    /// Whether the projected point lies on the track band.
    pub fn on_track(&self, point: &TrackPoint) -> bool {
        point.lateral.abs() <= self.half_width
    }

    /// Signed progress along the centreline from `from` to `to`, taking the shorter way round.
    pub fn progress(&self, from: &TrackPoint, to: &TrackPoint) -> f64 {
        let lap = self.lap_length();
        let mut ds = (to.arc - from.arc).rem_euclid(lap);
        if ds > 0.5 * lap {
            ds -= lap;
        }
        ds
    }
}

/// An invalid track geometry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    /// The axes or width do not form a valid band.
    #[error(
        "track: need finite a ≥ b > 0 and 0 < half_width < b²/a, got a = {a}, b = {b}, \
         half_width = {half_width}"
    )]
    Geometry {
        /// Semi-major axis given.
        a: f64,
        /// Semi-minor axis given.
        b: f64,
        /// Half-width given.
        half_width: f64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn track() -> EllipseTrack {
        EllipseTrack::new(30.0, 18.0, 4.0).unwrap()
    }

    #[test]
    fn lap_length_matches_ramanujan() {
        let (a, b) = (30.0_f64, 18.0_f64);
        let h = ((a - b) / (a + b)).powi(2);
        let ramanujan = PI * (a + b) * (1.0 + 3.0 * h / (10.0 + (4.0 - 3.0 * h).sqrt()));
        assert!((track().lap_length() - ramanujan).abs() < 1e-6 * ramanujan);
    }

    #[test]
    fn track_coordinates_round_trip() {
        let tr = track();
        for k in 0..50 {
            let arc = tr.lap_length() * k as f64 / 50.0 + 0.37;
            for &lat in &[-3.9, -1.0, 0.0, 2.5, 6.0] {
                let [x, y, h] = tr.to_world(arc, lat, 0.3);
                let p = tr.project(x, y);
                let ds = tr.progress(
                    &TrackPoint {
                        param: 0.0,
                        arc,
                        lateral: 0.0,
                    },
                    &p,
                );
                assert!(ds.abs() < 1e-6, "arc {arc} lat {lat}: Δs = {ds}");
                assert!((p.lateral - lat).abs() < 1e-6);
                assert!((tr.relative_heading(&p, h) - 0.3).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn progress_wraps_across_the_start_line() {
        let tr = track();
        let lap = tr.lap_length();
        let a = TrackPoint {
            param: 0.0,
            arc: lap - 0.4,
            lateral: 0.0,
        };
        let b = TrackPoint {
            param: 0.0,
            arc: 0.6,
            lateral: 0.0,
        };
        assert!((tr.progress(&a, &b) - 1.0).abs() < 1e-12);
        assert!((tr.progress(&b, &a) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn invalid_geometry_is_rejected() {
        assert!(matches!(
            EllipseTrack::new(30.0, 18.0, 11.0),
            Err(TrackError::Geometry { .. })
        ));
        assert!(EllipseTrack::new(10.0, 20.0, 1.0).is_err());
    }
}
