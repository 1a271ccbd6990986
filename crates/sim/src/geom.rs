//! Small geometric helpers for swept (continuous) checks over one time step.

use glam::DVec2;

pub use crate::orca::dist_sq_point_segment;

/// Minimum distance between two points moving linearly over one step:
/// `a0 → a1` and `b0 → b1` (CrowdNav's relative point-to-segment check).
pub fn swept_distance(a0: DVec2, a1: DVec2, b0: DVec2, b1: DVec2) -> f64 {
    // Relative motion of b seen from a: from b0 - a0 to b1 - a1.
    dist_sq_point_segment(b0 - a0, b1 - a1, DVec2::ZERO).sqrt()
}

/// Minimum distance between segments p0–p1 and q0–q1.
pub fn segment_distance(p0: DVec2, p1: DVec2, q0: DVec2, q1: DVec2) -> f64 {
    if segments_intersect(p0, p1, q0, q1) {
        return 0.0;
    }
    dist_sq_point_segment(q0, q1, p0)
        .min(dist_sq_point_segment(q0, q1, p1))
        .min(dist_sq_point_segment(p0, p1, q0))
        .min(dist_sq_point_segment(p0, p1, q1))
        .sqrt()
}

fn segments_intersect(p0: DVec2, p1: DVec2, q0: DVec2, q1: DVec2) -> bool {
    let d1 = (p1 - p0).perp_dot(q0 - p0);
    let d2 = (p1 - p0).perp_dot(q1 - p0);
    let d3 = (q1 - q0).perp_dot(p0 - q0);
    let d4 = (q1 - q0).perp_dot(p1 - q0);
    ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn swept_distance_catches_crossing_inside_a_step() {
        // Two points swap places through each other: end states are 2 m apart,
        // but they meet half-way.
        let d = swept_distance(DVec2::new(-1.0, 0.0), DVec2::new(1.0, 0.0), DVec2::new(1.0, 0.0), DVec2::new(-1.0, 0.0));
        assert!(d < 1e-12);
        let d = swept_distance(DVec2::ZERO, DVec2::ZERO, DVec2::new(3.0, 4.0), DVec2::new(3.0, 4.0));
        assert!((d - 5.0).abs() < 1e-12);
    }

    #[test]
    fn segment_distance_cases() {
        let o = DVec2::ZERO;
        assert_eq!(segment_distance(DVec2::new(-1.0, 0.0), DVec2::new(1.0, 0.0), DVec2::new(0.0, -1.0), DVec2::new(0.0, 1.0)), 0.0);
        let d = segment_distance(o, DVec2::new(1.0, 0.0), DVec2::new(0.5, 2.0), DVec2::new(0.5, 1.0));
        assert!((d - 1.0).abs() < 1e-12);
    }
}
