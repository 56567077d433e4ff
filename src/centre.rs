//! Where the formation centre is at time t (SPEC 1.7): static, or along
//! waypoints at a speed, stopping at the end or looping. (A centre that
//! follows a target vehicle is resolved by the daemon from that vehicle's
//! position; see `CentreMotion::Follow`.)
//!
//! Positions in the fleet frame (NED metres), velocities in m/s, time in
//! seconds since the motion began.

use crate::field::Vec3;

/// A polyline the centre runs along at constant speed.
#[derive(Debug, Clone, PartialEq)]
pub struct WaypointPath {
    points: Vec<Vec3>,
    speed: f64,
    looped: bool,
    /// Cumulative length at the start of each leg; one more entry than legs.
    cumulative: Vec<f64>,
}

impl WaypointPath {
    /// A path through `points` (at least one) at `speed` m/s (> 0). With
    /// `looped`, a closing leg runs from the last point back to the first.
    pub fn new(points: Vec<Vec3>, speed: f64, looped: bool) -> WaypointPath {
        let mut legs: Vec<(Vec3, Vec3)> = points.windows(2).map(|w| (w[0], w[1])).collect();
        if looped && points.len() > 1 {
            if let (Some(last), Some(first)) = (points.last(), points.first()) {
                legs.push((*last, *first));
            }
        }
        let mut cumulative = vec![0.0];
        let mut total = 0.0;
        for (a, b) in &legs {
            total += (b - a).norm();
            cumulative.push(total);
        }
        WaypointPath {
            points,
            speed,
            looped,
            cumulative,
        }
    }

    /// Total length of one pass, metres (including the closing leg when looped).
    pub fn length(&self) -> f64 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }

    fn leg(&self, i: usize) -> (Vec3, Vec3) {
        let a = self.points[i];
        let b = self.points[(i + 1) % self.points.len()];
        (a, b)
    }

    /// Position and velocity `elapsed` seconds after the motion began.
    /// Before it began (`elapsed <= 0`) the centre waits at the first point.
    pub fn sample(&self, elapsed: f64) -> (Vec3, Vec3) {
        let first = self.points.first().copied().unwrap_or_default();
        let total = self.length();
        if elapsed.is_nan() || elapsed <= 0.0 || total <= 0.0 || !self.speed.is_finite() {
            return (first, Vec3::zeros());
        }
        let mut s = elapsed * self.speed;
        if self.looped {
            s %= total;
        } else if s >= total {
            return (self.points.last().copied().unwrap_or(first), Vec3::zeros());
        }
        // The leg holding arc length s: the last cumulative start <= s.
        let legs = self.cumulative.len() - 1;
        let i = match self
            .cumulative
            .binary_search_by(|c| c.partial_cmp(&s).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i.min(legs - 1),
            Err(i) => i.saturating_sub(1).min(legs - 1),
        };
        let (a, b) = self.leg(i);
        let len = self.cumulative[i + 1] - self.cumulative[i];
        if len <= 0.0 {
            return (a, Vec3::zeros());
        }
        let dir = (b - a) / len;
        (a + dir * (s - self.cumulative[i]), dir * self.speed)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn path(looped: bool) -> WaypointPath {
        WaypointPath::new(
            vec![
                Vec3::zeros(),
                Vec3::new(1000.0, 0.0, 0.0),
                Vec3::new(1000.0, 600.0, 0.0),
            ],
            0.5,
            looped,
        )
    }

    #[test]
    fn waits_at_the_first_point_before_starting() {
        assert_eq!(path(false).sample(-3.0), (Vec3::zeros(), Vec3::zeros()));
        assert_eq!(path(false).sample(0.0), (Vec3::zeros(), Vec3::zeros()));
    }

    #[test]
    fn runs_the_legs_at_speed_and_stops() {
        let p = path(false);
        assert_eq!(p.length(), 1600.0);
        let (c, v) = p.sample(100.0);
        assert_eq!(c, Vec3::new(50.0, 0.0, 0.0));
        assert_eq!(v, Vec3::new(0.5, 0.0, 0.0));
        let (c, v) = p.sample(2000.0 + 200.0);
        assert!((c - Vec3::new(1000.0, 100.0, 0.0)).norm() < 1e-9);
        assert_eq!(v, Vec3::new(0.0, 0.5, 0.0));
        let (c, v) = p.sample(4000.0);
        assert_eq!(c, Vec3::new(1000.0, 600.0, 0.0));
        assert_eq!(v, Vec3::zeros());
    }

    #[test]
    fn loops_back_to_the_start() {
        let p = WaypointPath::new(
            vec![
                Vec3::zeros(),
                Vec3::new(800.0, 0.0, 0.0),
                Vec3::new(800.0, 600.0, 0.0),
            ],
            0.5,
            true,
        );
        assert_eq!(p.length(), 2400.0);
        let (c, v) = p.sample(2400.0 / 0.5 + 100.0);
        assert!((c - Vec3::new(50.0, 0.0, 0.0)).norm() < 1e-9);
        assert_eq!(v, Vec3::new(0.5, 0.0, 0.0));
        // On the closing leg the velocity points home.
        let (_, v) = p.sample(1700.0 / 0.5);
        assert!((v - Vec3::new(-0.4, -0.3, 0.0)).norm() < 1e-12);
    }
}
