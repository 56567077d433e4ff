//! The simulated autopilots' parameters and how each encodes them on the
//! wire (SPEC section 4).
//!
//! `PARAM_VALUE.param_value` is an `f32`. PX4 sends integer parameters
//! *bytewise*: the four bytes of the `i32` are copied into the float field
//! (`MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`). ArduPilot *casts* them:
//! the float holds the integer's value (`..._PARAM_ENCODE_C_CAST`).

use mavlink::dialects::common::MavParamType;

use crate::vehicle::Personality;

/// How a parameter is stored by the autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    /// A 32-bit float.
    Real32,
    /// A signed 32-bit integer (PX4's only integer type).
    Int32,
    /// A signed 16-bit integer (e.g. ArduPilot `AP_Int16`).
    Int16,
    /// A signed 8-bit integer (e.g. ArduPilot `AP_Int8`).
    Int8,
}

impl ParamKind {
    /// The MAVLink type code of this kind.
    pub fn mav_type(self) -> MavParamType {
        match self {
            ParamKind::Real32 => MavParamType::MAV_PARAM_TYPE_REAL32,
            ParamKind::Int32 => MavParamType::MAV_PARAM_TYPE_INT32,
            ParamKind::Int16 => MavParamType::MAV_PARAM_TYPE_INT16,
            ParamKind::Int8 => MavParamType::MAV_PARAM_TYPE_INT8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, ParamKind::Real32)
    }

    fn integer_range(self) -> (f64, f64) {
        match self {
            ParamKind::Real32 => (f32::MIN as f64, f32::MAX as f64),
            ParamKind::Int32 => (i32::MIN as f64, i32::MAX as f64),
            ParamKind::Int16 => (i16::MIN as f64, i16::MAX as f64),
            ParamKind::Int8 => (i8::MIN as f64, i8::MAX as f64),
        }
    }
}

/// One parameter: name (at most 16 characters), kind, value and the range
/// the autopilot accepts for it.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// The parameter id as sent in `param_id`.
    pub name: &'static str,
    /// Storage type.
    pub kind: ParamKind,
    /// Current value (an integer value for integer kinds).
    pub value: f64,
    /// Smallest accepted value.
    pub min: f64,
    /// Largest accepted value.
    pub max: f64,
}

/// The defaults of one personality, in the order `PARAM_REQUEST_LIST`
/// reports them (their `param_index`).
pub fn defaults(personality: Personality, system_id: u8) -> Vec<Param> {
    match personality {
        Personality::Px4 => vec![
            // Offboard loss timeout, seconds.
            Param {
                name: "COM_OF_LOSS_T",
                kind: ParamKind::Real32,
                value: 1.0,
                min: 0.0,
                max: 60.0,
            },
            // Offboard loss action (without RC): 0..2 position/altitude/manual
            // (these need RC, so the vehicle holds), 3 return, 4 land, 5 hold.
            Param {
                name: "COM_OBL_RC_ACT",
                kind: ParamKind::Int32,
                value: 0.0,
                min: 0.0,
                max: 7.0,
            },
            // Take-off altitude above the arming point, metres.
            Param {
                name: "MIS_TAKEOFF_ALT",
                kind: ParamKind::Real32,
                value: 2.5,
                min: 0.0,
                max: 1000.0,
            },
            Param {
                name: "MAV_SYS_ID",
                kind: ParamKind::Int32,
                value: f64::from(system_id),
                min: 1.0,
                max: 250.0,
            },
        ],
        Personality::ArduPilot => vec![
            // Guided-mode velocity command timeout, seconds.
            Param {
                name: "GUID_TIMEOUT",
                kind: ParamKind::Real32,
                value: 3.0,
                min: 0.1,
                max: 5.0,
            },
            Param {
                name: "SYSID_THISMAV",
                kind: ParamKind::Int16,
                value: f64::from(system_id),
                min: 1.0,
                max: 255.0,
            },
        ],
    }
}

/// Encode `param`'s value into `PARAM_VALUE.param_value` the way
/// `personality` does.
pub fn encode(personality: Personality, param: &Param) -> f32 {
    if !param.kind.is_integer() {
        return param.value as f32;
    }
    match personality {
        Personality::Px4 => f32::from_bits(param.value as i32 as u32),
        Personality::ArduPilot => param.value as f32,
    }
}

/// Decode a `PARAM_SET` value sent with `wire_type` for `personality`.
/// Returns `None` when the value cannot be a value of that type (not finite,
/// a fraction for an integer type, or out of the type's range).
pub fn decode(personality: Personality, wire_type: MavParamType, raw: f32) -> Option<f64> {
    let kind = match wire_type {
        MavParamType::MAV_PARAM_TYPE_REAL32 => ParamKind::Real32,
        MavParamType::MAV_PARAM_TYPE_INT32 => ParamKind::Int32,
        MavParamType::MAV_PARAM_TYPE_INT16 => ParamKind::Int16,
        MavParamType::MAV_PARAM_TYPE_INT8 => ParamKind::Int8,
        _ => return None,
    };
    if kind.is_integer() && personality == Personality::Px4 {
        // Bytewise: the float's bits are the integer's bits.
        let i = raw.to_bits() as i32;
        return Some(f64::from(i));
    }
    let v = f64::from(raw);
    if !v.is_finite() {
        return None;
    }
    if kind.is_integer() {
        let (lo, hi) = kind.integer_range();
        // ArduPilot rounds a cast integer to the nearest value.
        let r = v.round();
        if r < lo || r > hi {
            return None;
        }
        return Some(r);
    }
    Some(v)
}

/// A personality's parameter table.
#[derive(Debug, Clone)]
pub struct ParamTable {
    params: Vec<Param>,
}

/// Why a `PARAM_SET` was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ParamSetError {
    /// No parameter of that name.
    #[error("no such parameter")]
    Unknown,
    /// The wire type differs from the stored type (PX4 refuses these).
    #[error("parameter type mismatch")]
    TypeMismatch,
    /// The value is not finite, not an integer for an integer parameter, or
    /// outside the parameter's accepted range.
    #[error("value not acceptable")]
    BadValue,
}

impl ParamTable {
    /// The defaults of `personality`.
    pub fn new(personality: Personality, system_id: u8) -> Self {
        Self {
            params: defaults(personality, system_id),
        }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// True when there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// All parameters in index order.
    pub fn iter(&self) -> impl Iterator<Item = &Param> {
        self.params.iter()
    }

    /// The parameter at `index`.
    pub fn by_index(&self, index: usize) -> Option<&Param> {
        self.params.get(index)
    }

    /// The index and parameter named `name`.
    pub fn by_name(&self, name: &str) -> Option<(usize, &Param)> {
        self.params.iter().enumerate().find(|(_, p)| p.name == name)
    }

    /// The current value of `name`, if it exists.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.by_name(name).map(|(_, p)| p.value)
    }

    /// Set `name` to `value` (already decoded), checking type and range.
    /// `wire_kind` is the type the sender declared, when it declared one.
    pub fn set(
        &mut self,
        personality: Personality,
        name: &str,
        wire_kind: Option<MavParamType>,
        value: f64,
    ) -> Result<usize, ParamSetError> {
        let index = self
            .by_name(name)
            .map(|(i, _)| i)
            .ok_or(ParamSetError::Unknown)?;
        let p = &mut self.params[index];
        if personality == Personality::Px4 {
            if let Some(t) = wire_kind {
                if t != p.kind.mav_type() {
                    return Err(ParamSetError::TypeMismatch);
                }
            }
        }
        let mut v = value;
        if !v.is_finite() {
            return Err(ParamSetError::BadValue);
        }
        if p.kind.is_integer() {
            v = v.round();
        }
        if v < p.min || v > p.max {
            return Err(ParamSetError::BadValue);
        }
        p.value = v;
        Ok(index)
    }

    /// Override a default at configuration time (no range check beyond
    /// finiteness): used by [`crate::VehicleConfig::param_overrides`].
    pub fn override_value(&mut self, name: &str, value: f64) -> bool {
        match self.params.iter_mut().find(|p| p.name == name) {
            Some(p) if value.is_finite() => {
                p.value = if p.kind.is_integer() {
                    value.round()
                } else {
                    value
                };
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_sends_integers_bytewise() {
        let t = ParamTable::new(Personality::Px4, 1);
        let (_, p) = t.by_name("COM_OBL_RC_ACT").expect("exists");
        let mut p = p.clone();
        p.value = 4.0;
        let wire = encode(Personality::Px4, &p);
        assert_eq!(
            wire.to_bits(),
            4u32,
            "the float carries the integer's bytes"
        );
        assert!(wire != 4.0, "not a cast");
        assert_eq!(
            decode(Personality::Px4, MavParamType::MAV_PARAM_TYPE_INT32, wire),
            Some(4.0)
        );
    }

    #[test]
    fn ardupilot_casts_integers() {
        let t = ParamTable::new(Personality::ArduPilot, 9);
        let (_, p) = t.by_name("SYSID_THISMAV").expect("exists");
        assert_eq!(p.kind, ParamKind::Int16);
        assert_eq!(encode(Personality::ArduPilot, p), 9.0);
        assert_eq!(
            decode(
                Personality::ArduPilot,
                MavParamType::MAV_PARAM_TYPE_INT16,
                9.0
            ),
            Some(9.0)
        );
        assert_eq!(
            decode(
                Personality::ArduPilot,
                MavParamType::MAV_PARAM_TYPE_INT16,
                1e9
            ),
            None
        );
    }

    #[test]
    fn floats_are_plain_for_both() {
        for pers in [Personality::Px4, Personality::ArduPilot] {
            let t = ParamTable::new(pers, 1);
            for p in t.iter().filter(|p| p.kind == ParamKind::Real32) {
                assert_eq!(encode(pers, p), p.value as f32);
            }
        }
        assert_eq!(
            decode(
                Personality::Px4,
                MavParamType::MAV_PARAM_TYPE_REAL32,
                f32::NAN
            ),
            None
        );
    }

    #[test]
    fn defaults_are_the_specified_ones() {
        let px4 = ParamTable::new(Personality::Px4, 1);
        assert_eq!(px4.get("COM_OF_LOSS_T"), Some(1.0));
        assert_eq!(px4.get("COM_OBL_RC_ACT"), Some(0.0));
        assert_eq!(px4.get("MIS_TAKEOFF_ALT"), Some(2.5));
        let ap = ParamTable::new(Personality::ArduPilot, 1);
        assert_eq!(ap.get("GUID_TIMEOUT"), Some(3.0));
        assert_eq!(
            ap.by_name("GUID_TIMEOUT").map(|(_, p)| p.kind),
            Some(ParamKind::Real32)
        );
    }

    #[test]
    fn set_checks_range_and_px4_type() {
        let mut t = ParamTable::new(Personality::Px4, 1);
        assert_eq!(
            t.set(
                Personality::Px4,
                "COM_OF_LOSS_T",
                Some(MavParamType::MAV_PARAM_TYPE_INT32),
                2.0
            ),
            Err(ParamSetError::TypeMismatch)
        );
        assert_eq!(
            t.set(
                Personality::Px4,
                "COM_OF_LOSS_T",
                Some(MavParamType::MAV_PARAM_TYPE_REAL32),
                -1.0
            ),
            Err(ParamSetError::BadValue)
        );
        assert_eq!(
            t.set(Personality::Px4, "NOPE", None, 1.0),
            Err(ParamSetError::Unknown)
        );
        assert!(t
            .set(
                Personality::Px4,
                "COM_OF_LOSS_T",
                Some(MavParamType::MAV_PARAM_TYPE_REAL32),
                2.5
            )
            .is_ok());
        assert_eq!(t.get("COM_OF_LOSS_T"), Some(2.5));
    }
}
