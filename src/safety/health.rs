//! The gate before an auto engage (SPEC 3.2: "position fresh and
//! healthy"): every reason not to arm and take off, in words for the log.

use std::fmt;
use std::time::Duration;

/// What the gate looks at, gathered by the caller at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthInputs {
    /// The autopilot link is up (heartbeat and handshake done).
    pub link_up: bool,
    /// Battery remaining, percent (0..=100), from `SYS_STATUS`
    /// `battery_remaining` through [`battery_percent`]; `None` when not
    /// reported or reported as unknown (-1).
    pub battery_percent: Option<u8>,
    /// The configured minimum, percent; `None` when none is configured
    /// (then the battery is not checked at all).
    pub battery_min: Option<u8>,
    /// Age of the newest own position; `None` when none ever arrived.
    pub position_age: Option<Duration>,
    /// The freshness limit (`position_timeout`).
    pub position_timeout: Duration,
    /// The vehicle's frame needs its `GPS_GLOBAL_ORIGIN` (no configured
    /// offset).
    pub needs_gps_origin: bool,
    /// That origin is known.
    pub gps_origin_known: bool,
}

impl HealthInputs {
    /// The inputs as one vehicle's state machine sees them at `now`, with
    /// the configured battery minimum (percent) and its
    /// `position_timeout`. A vehicle whose frame waits for its GPS origin
    /// has no fleet position yet, so it reports both `NoPosition` and
    /// `NoGpsOrigin`.
    pub fn from_vehicle(
        v: &crate::vehicle::Vehicle,
        now: Duration,
        battery_min: Option<u8>,
    ) -> HealthInputs {
        let frame = v.frame();
        HealthInputs {
            link_up: v.link() == crate::vehicle::LinkPhase::Up,
            battery_percent: v.battery().and_then(battery_percent),
            battery_min,
            position_age: v.last_fleet_position().map(|(t, _)| now.saturating_sub(t)),
            position_timeout: v.config().position_timeout,
            needs_gps_origin: v.config().frame == crate::frame::FrameSource::GpsOrigin,
            gps_origin_known: frame.is_some_and(|f| f.origin().is_some()),
        }
    }
}

/// `SYS_STATUS.battery_remaining` (percent, -1 = unknown) as a percentage,
/// or `None` for unknown or out-of-range values.
pub fn battery_percent(battery_remaining: i8) -> Option<u8> {
    u8::try_from(battery_remaining).ok().filter(|p| *p <= 100)
}

/// One reason the vehicle is not fit to engage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HealthProblem {
    /// No link to the autopilot.
    LinkDown,
    /// A minimum is configured but the autopilot reports no battery level.
    BatteryUnknown {
        /// The configured minimum, percent.
        min: u8,
    },
    /// The battery is below the minimum.
    BatteryLow {
        /// Reported, percent.
        remaining: u8,
        /// Configured minimum, percent.
        min: u8,
    },
    /// No position ever arrived.
    NoPosition,
    /// The newest position is too old.
    PositionStale {
        /// Its age.
        age: Duration,
        /// The limit.
        limit: Duration,
    },
    /// The frame needs the GPS origin and it is not known yet.
    NoGpsOrigin,
}

impl fmt::Display for HealthProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HealthProblem::LinkDown => write!(f, "no link to the autopilot"),
            HealthProblem::BatteryUnknown { min } => write!(
                f,
                "the autopilot reports no battery level and a minimum of {min} % is configured \
                 (check the battery monitor, or remove the minimum)"
            ),
            HealthProblem::BatteryLow { remaining, min } => write!(
                f,
                "battery at {remaining} %, below the configured minimum of {min} %"
            ),
            HealthProblem::NoPosition => write!(
                f,
                "no LOCAL_POSITION_NED received yet (no position estimate, or the stream was not granted)"
            ),
            HealthProblem::PositionStale { age, limit } => write!(
                f,
                "the last position is {:.2} s old, older than position_timeout = {:.2} s",
                age.as_secs_f64(),
                limit.as_secs_f64()
            ),
            HealthProblem::NoGpsOrigin => write!(
                f,
                "the vehicle's GPS_GLOBAL_ORIGIN is not known, and its frame needs it (no GPS fix or \
                 no EKF origin yet; or configure an offset)"
            ),
        }
    }
}

/// The auto-engage gate: `Ok` when fit, else every problem found, in a
/// fixed order (link, battery, position, origin).
pub fn health_check(inputs: &HealthInputs) -> Result<(), Vec<HealthProblem>> {
    let mut problems = Vec::new();
    if !inputs.link_up {
        problems.push(HealthProblem::LinkDown);
    }
    if let Some(min) = inputs.battery_min {
        match inputs.battery_percent {
            None => problems.push(HealthProblem::BatteryUnknown { min }),
            Some(remaining) if remaining < min => {
                problems.push(HealthProblem::BatteryLow { remaining, min })
            }
            Some(_) => {}
        }
    }
    match inputs.position_age {
        None => problems.push(HealthProblem::NoPosition),
        Some(age) if age > inputs.position_timeout => problems.push(HealthProblem::PositionStale {
            age,
            limit: inputs.position_timeout,
        }),
        Some(_) => {}
    }
    if inputs.needs_gps_origin && !inputs.gps_origin_known {
        problems.push(HealthProblem::NoGpsOrigin);
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(problems)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit() -> HealthInputs {
        HealthInputs {
            link_up: true,
            battery_percent: Some(80),
            battery_min: Some(30),
            position_age: Some(Duration::from_millis(50)),
            position_timeout: Duration::from_millis(500),
            needs_gps_origin: true,
            gps_origin_known: true,
        }
    }

    #[test]
    fn a_fit_vehicle_passes() {
        assert_eq!(health_check(&fit()), Ok(()));
    }

    #[test]
    fn each_rule_refuses() {
        let cases: [(HealthInputs, HealthProblem); 6] = [
            (
                HealthInputs {
                    link_up: false,
                    ..fit()
                },
                HealthProblem::LinkDown,
            ),
            (
                HealthInputs {
                    battery_percent: Some(29),
                    ..fit()
                },
                HealthProblem::BatteryLow {
                    remaining: 29,
                    min: 30,
                },
            ),
            (
                HealthInputs {
                    battery_percent: None,
                    ..fit()
                },
                HealthProblem::BatteryUnknown { min: 30 },
            ),
            (
                HealthInputs {
                    position_age: None,
                    ..fit()
                },
                HealthProblem::NoPosition,
            ),
            (
                HealthInputs {
                    position_age: Some(Duration::from_millis(501)),
                    ..fit()
                },
                HealthProblem::PositionStale {
                    age: Duration::from_millis(501),
                    limit: Duration::from_millis(500),
                },
            ),
            (
                HealthInputs {
                    gps_origin_known: false,
                    ..fit()
                },
                HealthProblem::NoGpsOrigin,
            ),
        ];
        for (inputs, want) in cases {
            assert_eq!(health_check(&inputs), Err(vec![want]));
            assert!(!want.to_string().is_empty());
        }
    }

    #[test]
    fn no_minimum_means_no_battery_check_and_origin_only_when_needed() {
        let i = HealthInputs {
            battery_min: None,
            battery_percent: None,
            needs_gps_origin: false,
            gps_origin_known: false,
            ..fit()
        };
        assert_eq!(health_check(&i), Ok(()));
        // Exactly at the minimum passes.
        let i = HealthInputs {
            battery_percent: Some(30),
            ..fit()
        };
        assert_eq!(health_check(&i), Ok(()));
    }

    #[test]
    fn all_problems_are_listed_in_order() {
        let i = HealthInputs {
            link_up: false,
            battery_percent: Some(5),
            position_age: None,
            gps_origin_known: false,
            ..fit()
        };
        assert_eq!(
            health_check(&i),
            Err(vec![
                HealthProblem::LinkDown,
                HealthProblem::BatteryLow {
                    remaining: 5,
                    min: 30
                },
                HealthProblem::NoPosition,
                HealthProblem::NoGpsOrigin,
            ])
        );
    }

    #[test]
    fn battery_percent_decoding() {
        assert_eq!(battery_percent(-1), None);
        assert_eq!(battery_percent(0), Some(0));
        assert_eq!(battery_percent(100), Some(100));
        assert_eq!(battery_percent(101), None);
        assert_eq!(battery_percent(i8::MIN), None);
    }
}
