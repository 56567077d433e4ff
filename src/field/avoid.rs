//! Collision and dispersion between two agents (SPEC 1.4, 3.17 and 3.18).

use super::{first_free_axis, Axis, Vec3, EPS_LEN};

/// One other agent's push on this one, split into its two parts (at most
/// one of them is non-zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidTerm {
    /// The collision part, from an agent closer than `dr_avoid`.
    pub collision: Vec3,
    /// The dispersion part, from an agent between `dr_avoid` and `r_spacing`.
    pub dispersion: Vec3,
}

/// The push of agent `other_id` at `q` on agent `id` at `p` (SPEC 1.4).
///
/// `S_avoid(r_co)` is `(2 dr_avoid - r_co) / dr_avoid` below `dr_avoid`,
/// `(r_spacing - r_co) / r_spacing` from `dr_avoid` up to `r_spacing`, and
/// zero beyond; the push is `S_avoid` times the unit vector from `q` to `p`.
/// Coincident agents (`r_co < 1e-9`) separate along the first free axis:
/// positive for the lower id, negative for the other.
///
/// Returns `None` when the other agent is out of reach (no contribution at
/// all, so callers can skip it and every neighbour search sums the same
/// terms). An obstacle passes `r_spacing <= dr_avoid` to get only the
/// collision part with its own radius as `dr_avoid`.
pub fn pair_push(
    id: u32,
    p: &Vec3,
    other_id: u32,
    q: &Vec3,
    dr_avoid: f64,
    r_spacing: f64,
    held: Option<Axis>,
) -> Option<AvoidTerm> {
    let diff = p - q;
    let r_co = diff.norm();
    let reach = dr_avoid.max(r_spacing);
    if r_co >= reach || r_co.is_nan() {
        return None;
    }
    let dir = if r_co < EPS_LEN {
        let axis = first_free_axis(held);
        if id < other_id {
            axis
        } else {
            -axis
        }
    } else {
        diff / r_co
    };
    if r_co < dr_avoid {
        let s = (2.0 * dr_avoid - r_co) / dr_avoid;
        Some(AvoidTerm {
            collision: s * dir,
            dispersion: Vec3::zeros(),
        })
    } else {
        let s = (r_spacing - r_co) / r_spacing;
        Some(AvoidTerm {
            collision: Vec3::zeros(),
            dispersion: s * dir,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const DR: f64 = 5.0;
    const RS: f64 = 95.0;

    fn push_at(dist: f64) -> Option<AvoidTerm> {
        pair_push(
            1,
            &Vec3::new(dist, 0.0, 0.0),
            2,
            &Vec3::zeros(),
            DR,
            RS,
            None,
        )
    }

    #[test]
    fn collision_part_below_dr_avoid() {
        let t = push_at(2.0).unwrap();
        assert_eq!(t.dispersion, Vec3::zeros());
        assert!((t.collision - Vec3::new((10.0 - 2.0) / 5.0, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn exactly_at_dr_avoid_is_dispersion() {
        let t = push_at(DR).unwrap();
        assert_eq!(t.collision, Vec3::zeros());
        assert!((t.dispersion.x - (RS - DR) / RS).abs() < 1e-15);
        // Just below it, the collision part is (2 dr - r)/dr, just above 1.
        let t = push_at(DR - 1e-9).unwrap();
        assert!((t.collision.x - 1.0).abs() < 1e-9);
    }

    #[test]
    fn exactly_at_r_spacing_is_out_of_reach() {
        assert!(push_at(RS).is_none());
        let t = push_at(RS - 1e-6).unwrap();
        assert!(t.dispersion.x > 0.0 && t.dispersion.x < 1e-7);
    }

    #[test]
    fn push_points_away_from_the_other_agent() {
        let p = Vec3::new(10.0, 20.0, 20.0);
        let t = pair_push(3, &p, 1, &Vec3::zeros(), DR, RS, None).unwrap();
        let dir = p / 30.0;
        assert!((t.dispersion.normalize() - dir).norm() < 1e-12);
        // The other way round the push is opposite.
        let t2 = pair_push(1, &Vec3::zeros(), 3, &p, DR, RS, None).unwrap();
        assert!((t.dispersion + t2.dispersion).norm() < 1e-15);
    }

    #[test]
    fn coincident_agents_separate_by_id() {
        let p = Vec3::new(4.0, 4.0, 4.0);
        let lo = pair_push(2, &p, 7, &p, DR, RS, None).unwrap();
        let hi = pair_push(7, &p, 2, &p, DR, RS, None).unwrap();
        assert_eq!(lo.collision, Vec3::new(2.0, 0.0, 0.0));
        assert_eq!(hi.collision, Vec3::new(-2.0, 0.0, 0.0));
        // With north held they separate along east.
        let lo = pair_push(2, &p, 7, &p, DR, RS, Some(Axis::North)).unwrap();
        assert_eq!(lo.collision, Vec3::new(0.0, 2.0, 0.0));
    }

    #[test]
    fn obstacle_form_has_no_dispersion() {
        // r_spacing <= radius: only the collision part, with the radius as dr_avoid.
        let radius = 8.0;
        let t = pair_push(
            1,
            &Vec3::new(6.0, 0.0, 0.0),
            9,
            &Vec3::zeros(),
            radius,
            0.0,
            None,
        )
        .unwrap();
        assert!((t.collision.x - (16.0 - 6.0) / 8.0).abs() < 1e-15);
        assert!(pair_push(
            1,
            &Vec3::new(8.0, 0.0, 0.0),
            9,
            &Vec3::zeros(),
            radius,
            0.0,
            None
        )
        .is_none());
    }
}
