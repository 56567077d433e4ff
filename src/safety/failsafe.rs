//! What each autopilot does when the daemon dies (its setpoints stop), from
//! the parameters read at start-up, and warnings when that leaves the
//! vehicle without a useful failsafe.
//!
//! - PX4: after `COM_OF_LOSS_T` seconds (float) without offboard setpoints
//!   it takes the action `COM_OBL_RC_ACT` (int32): 0 Position mode,
//!   1 Altitude mode, 2 Stabilized (Manual), 3 Return, 4 Land, 5 Hold,
//!   6 Terminate, 7 Disarm (PX4 `commander` parameter definitions; older
//!   versions call 2 "Manual", 7 "Lockdown", and have -1 "Disabled").
//!   Until then it keeps its last setpoint: with velocity setpoints it
//!   flies on at the last velocity.
//! - ArduPilot Copter: `GUID_TIMEOUT` seconds (float) after the last
//!   velocity setpoint it stops and hovers, still in GUIDED, until a pilot,
//!   an operator or another failsafe (battery) acts.

/// PX4's `COM_OBL_RC_ACT`, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4OffboardLossAction {
    /// -1 (older PX4): no action.
    Disabled,
    /// 0: Position mode (a pilot on the sticks holds the vehicle).
    Position,
    /// 1: Altitude mode (holds altitude only; drifts without a pilot).
    Altitude,
    /// 2: Stabilized / Manual (a pilot must fly it).
    Stabilized,
    /// 3: Return to launch.
    Return,
    /// 4: Land in place.
    Land,
    /// 5: Hold (loiter in place).
    Hold,
    /// 6: Flight termination: motors off.
    Terminate,
    /// 7: Disarm (older PX4: Lockdown): motors off.
    Disarm,
    /// Any other value.
    Unknown(i32),
}

impl Px4OffboardLossAction {
    /// Decode the parameter's value.
    pub fn from_param(v: i32) -> Px4OffboardLossAction {
        match v {
            -1 => Px4OffboardLossAction::Disabled,
            0 => Px4OffboardLossAction::Position,
            1 => Px4OffboardLossAction::Altitude,
            2 => Px4OffboardLossAction::Stabilized,
            3 => Px4OffboardLossAction::Return,
            4 => Px4OffboardLossAction::Land,
            5 => Px4OffboardLossAction::Hold,
            6 => Px4OffboardLossAction::Terminate,
            7 => Px4OffboardLossAction::Disarm,
            other => Px4OffboardLossAction::Unknown(other),
        }
    }
}

/// PX4 sends integer parameters bytewise in `PARAM_VALUE.param_value`
/// (the int32's bits in the float): the integer back.
pub fn px4_int_param(param_value: f32) -> i32 {
    i32::from_ne_bytes(param_value.to_bits().to_ne_bytes())
}

/// ArduPilot casts integer parameters to float: the integer back, or
/// `None` for a value that is not a whole number in range.
pub fn ardupilot_int_param(param_value: f32) -> Option<i32> {
    let v = f64::from(param_value);
    (v.is_finite() && v.fract() == 0.0 && v >= f64::from(i32::MIN) && v <= f64::from(i32::MAX))
        .then_some(v as i32)
}

/// The failsafe parameters read at start-up (`None`: not read or not
/// answered).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FailsafeParams {
    /// PX4.
    Px4 {
        /// `COM_OF_LOSS_T`, seconds.
        com_of_loss_t: Option<f32>,
        /// `COM_OBL_RC_ACT`, decoded with [`px4_int_param`].
        com_obl_rc_act: Option<i32>,
    },
    /// ArduPilot Copter.
    ArduPilot {
        /// `GUID_TIMEOUT`, seconds.
        guid_timeout: Option<f32>,
    },
}

/// What happens when the daemon dies, in words.
#[derive(Debug, Clone, PartialEq)]
pub struct FailsafeReport {
    /// After how long the autopilot acts, seconds, if known.
    pub after_s: Option<f64>,
    /// What it then does.
    pub action: String,
    /// How far the vehicle may fly on its last setpoint before that, at
    /// `v_max`, metres (PX4 keeps the last velocity; ArduPilot too until
    /// its timeout), if known.
    pub drift_m: Option<f64>,
    /// True when the vehicle is left with no autonomous failsafe action
    /// (none configured, one that needs a pilot, or unknown).
    pub no_action: bool,
    /// Warnings for the log, one line each.
    pub warnings: Vec<String>,
}

/// A delay longer than this (seconds) gets a warning: the vehicle flies on
/// its last velocity that long.
const LONG_DELAY_S: f64 = 3.0;

fn delay(name: &str, v: Option<f32>, warnings: &mut Vec<String>) -> Option<f64> {
    match v.map(f64::from) {
        None => {
            warnings.push(format!(
                "{name} could not be read: how long the vehicle flies on after the daemon stops is unknown"
            ));
            None
        }
        Some(t) if !t.is_finite() || t < 0.0 => {
            warnings.push(format!("{name} = {t}: not a usable time"));
            None
        }
        Some(t) => {
            if t > LONG_DELAY_S {
                warnings.push(format!(
                    "{name} = {t:.1} s: after the daemon stops the vehicle keeps its last velocity for that long"
                ));
            }
            Some(t)
        }
    }
}

/// What the vehicle does when the daemon's setpoints stop, for these
/// parameters, with `v_max` (m/s) the fastest setpoint it may be flying
/// on.
pub fn assess_failsafe(params: &FailsafeParams, v_max: f64) -> FailsafeReport {
    let mut warnings = Vec::new();
    let v = if v_max.is_finite() && v_max > 0.0 {
        v_max
    } else {
        0.0
    };
    match *params {
        FailsafeParams::Px4 {
            com_of_loss_t,
            com_obl_rc_act,
        } => {
            let after_s = delay("PX4 COM_OF_LOSS_T", com_of_loss_t, &mut warnings);
            use Px4OffboardLossAction as A;
            let (action, no_action, warn): (String, bool, Option<&str>) =
                match com_obl_rc_act.map(A::from_param) {
                    None => (
                        "unknown (COM_OBL_RC_ACT not read)".into(),
                        true,
                        Some("COM_OBL_RC_ACT could not be read: the offboard-loss action is unknown"),
                    ),
                    Some(A::Disabled) => (
                        "nothing: the offboard-loss failsafe is disabled".into(),
                        true,
                        Some("COM_OBL_RC_ACT = -1 (disabled): no failsafe when the daemon stops"),
                    ),
                    Some(A::Position) => (
                        "switches to Position mode: holds only with a pilot on the sticks; without RC, PX4's RC-loss failsafe (NAV_RCL_ACT) decides".into(),
                        true,
                        Some("COM_OBL_RC_ACT = 0 (Position mode): needs a pilot with RC in hand for every vehicle; set 5 (Hold) or 4 (Land) for an autonomous action"),
                    ),
                    Some(A::Altitude) => (
                        "switches to Altitude mode: holds altitude, drifts with the wind unless a pilot flies it".into(),
                        true,
                        Some("COM_OBL_RC_ACT = 1 (Altitude mode): the vehicle drifts without a pilot; set 5 (Hold) or 4 (Land)"),
                    ),
                    Some(A::Stabilized) => (
                        "switches to Stabilized/Manual: a pilot must fly it".into(),
                        true,
                        Some("COM_OBL_RC_ACT = 2 (Stabilized): no autonomous action at all; set 5 (Hold) or 4 (Land)"),
                    ),
                    Some(A::Return) => (
                        "returns to launch at its RTL altitude".into(),
                        false,
                        Some("COM_OBL_RC_ACT = 3 (Return): every vehicle flies to its own home through the formation; hold (5) is safer near other vehicles"),
                    ),
                    Some(A::Land) => ("lands in place".into(), false, None),
                    Some(A::Hold) => ("holds position (AUTO.LOITER)".into(), false, None),
                    Some(A::Terminate) => (
                        "terminates the flight: motors off, the vehicle falls".into(),
                        false,
                        Some("COM_OBL_RC_ACT = 6 (Terminate): the vehicle FALLS when the daemon stops; never near people"),
                    ),
                    Some(A::Disarm) => (
                        "disarms: motors off, the vehicle falls".into(),
                        false,
                        Some("COM_OBL_RC_ACT = 7 (Disarm): the vehicle FALLS when the daemon stops; never near people"),
                    ),
                    Some(A::Unknown(x)) => (
                        format!("unknown (COM_OBL_RC_ACT = {x})"),
                        true,
                        Some("COM_OBL_RC_ACT has a value this daemon does not know"),
                    ),
                };
            if let Some(w) = warn {
                warnings.push(w.to_string());
            }
            FailsafeReport {
                after_s,
                action,
                drift_m: after_s.map(|t| t * v),
                no_action,
                warnings,
            }
        }
        FailsafeParams::ArduPilot { guid_timeout } => {
            let after_s = delay("ArduPilot GUID_TIMEOUT", guid_timeout, &mut warnings);
            let no_action = after_s.is_none();
            warnings.push(
                "ArduPilot stops and hovers in GUIDED when the daemon stops, and stays there: \
                 nothing lands it but a pilot, an operator or its battery failsafe"
                    .to_string(),
            );
            FailsafeReport {
                after_s,
                action: if no_action {
                    "unknown (GUID_TIMEOUT not read; ArduPilot's default is to stop after 3 s)"
                        .into()
                } else {
                    "stops and hovers in GUIDED".into()
                },
                drift_m: after_s.map(|t| t * v),
                no_action,
                warnings,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn px4(t: Option<f32>, act: Option<i32>) -> FailsafeReport {
        assess_failsafe(
            &FailsafeParams::Px4 {
                com_of_loss_t: t,
                com_obl_rc_act: act,
            },
            2.0,
        )
    }

    #[test]
    fn px4_defaults_warn_that_a_pilot_is_needed() {
        // PX4's defaults: COM_OF_LOSS_T = 1.0, COM_OBL_RC_ACT = 0.
        let r = px4(Some(1.0), Some(0));
        assert!(r.no_action);
        assert_eq!(r.after_s, Some(1.0));
        assert_eq!(r.drift_m, Some(2.0));
        assert!(r.warnings.iter().any(|w| w.contains("Position mode")));
    }

    #[test]
    fn px4_hold_and_land_are_quiet() {
        for act in [4, 5] {
            let r = px4(Some(1.0), Some(act));
            assert!(!r.no_action);
            assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        }
    }

    #[test]
    fn px4_falling_and_unknown_actions_warn() {
        for act in [6, 7] {
            let r = px4(Some(1.0), Some(act));
            assert!(r.warnings.iter().any(|w| w.contains("FALLS")));
        }
        for act in [-1, 1, 2, 42] {
            assert!(px4(Some(1.0), Some(act)).no_action, "{act}");
        }
        let r = px4(None, None);
        assert!(r.no_action && r.after_s.is_none() && r.warnings.len() == 2);
        let r = px4(Some(10.0), Some(5));
        assert!(r.warnings.iter().any(|w| w.contains("10.0 s")));
        assert_eq!(px4(Some(f32::NAN), Some(5)).after_s, None);
    }

    #[test]
    fn ardupilot_hovers_in_guided() {
        let r = assess_failsafe(
            &FailsafeParams::ArduPilot {
                guid_timeout: Some(3.0),
            },
            2.0,
        );
        assert!(!r.no_action);
        assert_eq!(r.drift_m, Some(6.0));
        assert!(r.action.contains("hovers"));
        let r = assess_failsafe(&FailsafeParams::ArduPilot { guid_timeout: None }, 2.0);
        assert!(r.no_action);
    }

    #[test]
    fn param_decoding() {
        // PX4 puts the int32's bytes in the float.
        assert_eq!(px4_int_param(f32::from_bits(5)), 5);
        assert_eq!(px4_int_param(f32::from_bits((-1i32) as u32)), -1);
        assert_eq!(ardupilot_int_param(5.0), Some(5));
        assert_eq!(ardupilot_int_param(5.5), None);
        assert_eq!(ardupilot_int_param(f32::NAN), None);
    }
}
