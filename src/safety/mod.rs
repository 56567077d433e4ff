//! The safety layer of SPEC 7 (flying only): pure maths and checks that sit
//! between the field and the setpoint, `v_field -> safety -> setpoint`.
//!
//! - [`Fence`]: a polygon or cylinder geofence with an altitude floor and
//!   ceiling; signed distances (positive inside) and outward normals.
//! - [`make_safe`], [`filter`], [`SafetyFilter`]: speed caps, the slew
//!   limit, the fence's braking envelope (only ever removing motion towards
//!   a boundary, except the way back in beyond the soft margin), breach
//!   detection beyond the hard margin, the minimum altitude.
//! - [`close_pairs`]: the separation monitor (every pair closer than
//!   `dr_avoid`, in a fixed order).
//! - [`health_check`]: the gate before an auto engage.
//! - [`assess_failsafe`]: what each autopilot does when the daemon dies,
//!   from the parameters read at start-up, and warnings when that is
//!   nothing useful.
//!
//! Sans-IO and pure: no clock, no sockets; time comes in as arguments.
//! Frames: fleet-frame NED metres and m/s; altitudes up-positive metres
//! above the fleet origin (`alt = -down`), as in the configuration.
//! Nothing here ever returns a non-finite velocity: a non-finite input
//! gives zero.

mod failsafe;
mod fence;
mod filter;
mod health;

pub use failsafe::{
    ardupilot_int_param, assess_failsafe, px4_int_param, FailsafeParams, FailsafeReport,
    Px4OffboardLossAction,
};
pub use fence::{
    Boundary, Fence, FenceError, FenceShape, Margins, DEFAULT_HARD_MARGIN, DEFAULT_RETURN_SPEED,
    DEFAULT_SOFT_MARGIN,
};
pub use filter::{
    cap_speed, filter, limit_slew, make_safe, Applied, FenceState, Limits, LimitsError, SafeOutput,
    SafetyFilter, DEFAULT_A_MAX, DEFAULT_DT_MAX, DEFAULT_V_MAX_DOWN, DEFAULT_V_MAX_H,
    DEFAULT_V_MAX_UP,
};
pub use health::{battery_percent, health_check, HealthInputs, HealthProblem};

use crate::field::Vec3;

/// What the daemon does to a vehicle beyond the fence's hard margin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BreachAction {
    /// Hold position (PX4 AUTO.LOITER, ArduPilot BRAKE). The default.
    #[default]
    Hold,
    /// Land where it is.
    Land,
    /// Return to launch: each vehicle to its own home, at its own RTL
    /// altitude, straight through the formation. Allowed per vehicle only,
    /// with a warning ([`BreachAction::warning`]).
    Rtl,
}

impl BreachAction {
    /// The action's name as written in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            BreachAction::Hold => "hold",
            BreachAction::Land => "land",
            BreachAction::Rtl => "rtl",
        }
    }

    /// The action for a configuration word (`hold`, `land`, `rtl`).
    pub fn from_name(s: &str) -> Option<BreachAction> {
        match s {
            "hold" => Some(BreachAction::Hold),
            "land" => Some(BreachAction::Land),
            "rtl" => Some(BreachAction::Rtl),
            _ => None,
        }
    }

    /// The warning to log when this action is configured, if any.
    pub fn warning(self) -> Option<&'static str> {
        match self {
            BreachAction::Rtl => Some(
                "breach action rtl: the vehicle will fly to its own home at its RTL altitude, \
                 ignoring the formation and the other vehicles; make sure that path is clear",
            ),
            BreachAction::Hold | BreachAction::Land => None,
        }
    }
}

/// Two agents closer than `dr_avoid`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosePair {
    /// The lower id.
    pub a: u32,
    /// The higher id.
    pub b: u32,
    /// Their distance, metres.
    pub distance: f64,
}

/// The separation monitor (SPEC 7): every pair of `agents` (id, fleet-frame
/// NED position) closer than `dr_avoid` metres, ordered by `(a, b)` with
/// `a < b`, whatever the input order. Entries with a non-finite position
/// are skipped, and so are pairs of one id given twice.
pub fn close_pairs(agents: &[(u32, Vec3)], dr_avoid: f64) -> Vec<ClosePair> {
    pair_summary(agents, dr_avoid).0
}

/// [`close_pairs`] and, from the same pass over every pair, the smallest
/// pair distance (metres; `None` with fewer than two usable agents).
pub fn pair_summary(agents: &[(u32, Vec3)], dr_avoid: f64) -> (Vec<ClosePair>, Option<f64>) {
    let mut sorted: Vec<(u32, Vec3)> = agents
        .iter()
        .filter(|(_, p)| p.iter().all(|x| x.is_finite()))
        .copied()
        .collect();
    sorted.sort_by_key(|(id, _)| *id);
    let mut out = Vec::new();
    let mut min: Option<f64> = None;
    for (k, (ia, pa)) in sorted.iter().enumerate() {
        for (ib, pb) in &sorted[k + 1..] {
            if ia == ib {
                continue;
            }
            let distance = (pa - pb).norm();
            min = Some(min.map_or(distance, |m: f64| m.min(distance)));
            if distance < dr_avoid {
                out.push(ClosePair {
                    a: *ia,
                    b: *ib,
                    distance,
                });
            }
        }
    }
    // Equal (a, b) can only come from repeated ids; keep a total order.
    out.sort_by(|x, y| {
        (x.a, x.b)
            .cmp(&(y.a, y.b))
            .then(x.distance.total_cmp(&y.distance))
    });
    (out, min)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn close_pairs_are_ordered_and_complete() {
        let agents = [
            (7, Vec3::new(0.0, 0.0, 0.0)),
            (3, Vec3::new(1.0, 0.0, 0.0)),
            (5, Vec3::new(10.0, 0.0, 0.0)),
            (1, Vec3::new(0.0, 1.5, 0.0)),
            (9, Vec3::new(f64::NAN, 0.0, 0.0)),
        ];
        let got = close_pairs(&agents, 2.0);
        let ids: Vec<(u32, u32)> = got.iter().map(|p| (p.a, p.b)).collect();
        assert_eq!(ids, vec![(1, 3), (1, 7), (3, 7)]);
        assert!((got[1].distance - 1.5).abs() < 1e-12);
        let mut rev = agents;
        rev.reverse();
        assert_eq!(close_pairs(&rev, 2.0), got);
        // Exactly at dr_avoid is not closer than it.
        assert!(close_pairs(&[(1, Vec3::zeros()), (2, Vec3::new(2.0, 0.0, 0.0))], 2.0).is_empty());
        // The same pass gives the smallest distance over every usable pair.
        let (_, min) = pair_summary(&agents, 2.0);
        assert_eq!(min, Some(1.0));
        assert_eq!(pair_summary(&agents[..1], 2.0).1, None);
    }

    #[test]
    fn breach_action_names() {
        for a in [BreachAction::Hold, BreachAction::Land, BreachAction::Rtl] {
            assert_eq!(BreachAction::from_name(a.name()), Some(a));
        }
        assert_eq!(BreachAction::default(), BreachAction::Hold);
        assert!(BreachAction::Rtl.warning().is_some());
        assert!(BreachAction::Hold.warning().is_none());
        assert_eq!(BreachAction::from_name("RTL"), None);
    }
}
