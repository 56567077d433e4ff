//! The velocity filter after the field (SPEC 7): speed caps, the slew
//! (acceleration) limit between setpoints, the fence's braking envelope, the
//! way back in from beyond the soft margin, and the minimum altitude.
//!
//! Velocities are fleet-frame NED m/s (`+down` is a descent); positions
//! fleet-frame NED metres; altitudes up-positive metres (`alt = -down`).
//!
//! The fence rule: towards a wall at distance `s` (metres, inside) the
//! vehicle may close at most at `sqrt(2 a_max s)` m/s, the speed from which
//! it can still stop at `a_max` before the wall (its braking distance
//! `v^2 / (2 a_max)` equals `s`). The filter only ever *removes* the part of
//! the command that closes on a wall faster than that; it never adds motion
//! towards any wall. The one motion it adds is the way back: a vehicle
//! outside by more than the soft margin is sent inwards at least at the
//! fence's `return_speed`; beyond the hard margin the output also reports a
//! breach, and the daemon takes the breach action.
//!
//! In discrete time a vehicle that brakes along the envelope overshoots a
//! flat wall by at most `a_max dt^2 / 2` (a millimetre at 20 Hz). Sliding
//! along a curved wall (a cylinder) it drifts out at second order in the
//! tick; the soft margin absorbs that and the way back starts beyond it.

use super::fence::{Fence, Wall};
use crate::field::{cap, Vec3};

/// Default horizontal speed cap, m/s.
pub const DEFAULT_V_MAX_H: f64 = 5.0;
/// Default climb speed cap, m/s.
pub const DEFAULT_V_MAX_UP: f64 = 2.0;
/// Default descent speed cap, m/s.
pub const DEFAULT_V_MAX_DOWN: f64 = 1.0;
/// Default acceleration limit, m/s².
pub const DEFAULT_A_MAX: f64 = 2.0;
/// Default longest tick gap the slew limit believes, seconds.
pub const DEFAULT_DT_MAX: f64 = 0.5;

/// Rounds of projections onto the walls before the final scaling.
const PROJECTION_ROUNDS: usize = 32;
/// Slack in the final constraint check, m/s.
const TOL: f64 = 1e-9;

/// Speed and acceleration limits (m/s, m/s², metres, seconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Horizontal speed cap, m/s (> 0).
    pub v_max_h: f64,
    /// Climb speed cap, m/s (> 0).
    pub v_max_up: f64,
    /// Descent speed cap, m/s (> 0).
    pub v_max_down: f64,
    /// Acceleration limit, m/s² (> 0): the slew limit between setpoints and
    /// the braking deceleration of the fence envelope.
    pub a_max: f64,
    /// Below this altitude (metres above the fleet origin, up-positive) no
    /// descending velocity is sent; `None` for no such floor.
    pub min_alt: Option<f64>,
    /// The slew limit treats a longer gap between setpoints as this long,
    /// seconds (> 0).
    pub dt_max: f64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            v_max_h: DEFAULT_V_MAX_H,
            v_max_up: DEFAULT_V_MAX_UP,
            v_max_down: DEFAULT_V_MAX_DOWN,
            a_max: DEFAULT_A_MAX,
            min_alt: None,
            dt_max: DEFAULT_DT_MAX,
        }
    }
}

/// A limit that is not usable, by its name.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("{name} = {value}: {reason}")]
pub struct LimitsError {
    /// The field (and proposed config key) name.
    pub name: &'static str,
    /// The value.
    pub value: f64,
    /// Why it is refused.
    pub reason: &'static str,
}

impl Limits {
    /// Every unusable value (empty when all are fine).
    pub fn validate(&self) -> Vec<LimitsError> {
        let mut out = Vec::new();
        for (name, value) in [
            ("v_max_h", self.v_max_h),
            ("v_max_up", self.v_max_up),
            ("v_max_down", self.v_max_down),
            ("a_max", self.a_max),
            ("dt_max", self.dt_max),
        ] {
            if !(value.is_finite() && value > 0.0) {
                out.push(LimitsError {
                    name,
                    value,
                    reason: "must be a finite number > 0",
                });
            }
        }
        if let Some(m) = self.min_alt {
            if !m.is_finite() {
                out.push(LimitsError {
                    name: "min_alt",
                    value: m,
                    reason: "must be a finite number",
                });
            }
        }
        out
    }

    fn usable(&self) -> bool {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        pos(self.v_max_h)
            && pos(self.v_max_up)
            && pos(self.v_max_down)
            && pos(self.a_max)
            && pos(self.dt_max)
            && self.min_alt.is_none_or(f64::is_finite)
    }
}

/// Where a vehicle stands relative to the fence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FenceState {
    /// No fence configured.
    NoFence,
    /// The position is not finite: nothing can be said (the output is zero).
    Unknown,
    /// Inside (or on the boundary); `margin` metres to the nearest boundary.
    Inside {
        /// Distance to the boundary, metres (>= 0).
        margin: f64,
    },
    /// Outside by at most the soft margin: no motion further out.
    Outside {
        /// Metres outside (> 0).
        by: f64,
    },
    /// Outside by more than the soft margin: commanded back in.
    Returning {
        /// Metres outside.
        by: f64,
    },
    /// Outside by more than the hard margin: the breach action is due
    /// (the velocity still points back in).
    Breach {
        /// Metres outside.
        by: f64,
    },
}

/// What the filter changed, for logs and counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Applied {
    /// A speed cap shortened the command.
    pub speed_cap: bool,
    /// The slew limit changed it.
    pub slew: bool,
    /// The fence removed motion towards a boundary.
    pub fence: bool,
    /// The vehicle was already closing on a boundary faster than its
    /// braking envelope allows: no outward motion at all was let through.
    pub overspeed: bool,
    /// The way back in was added.
    pub returning: bool,
    /// The minimum altitude removed a descent.
    pub min_alt: bool,
    /// An input (position, velocity, command, limits) was NaN, infinite or
    /// unusable: the output is zero.
    pub invalid_input: bool,
}

/// The filter's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafeOutput {
    /// The velocity to send, fleet-frame NED m/s; always finite.
    pub v: Vec3,
    /// Where the vehicle stands relative to the fence.
    pub fence: FenceState,
    /// What was changed.
    pub applied: Applied,
}

impl SafeOutput {
    /// True when the breach action is due.
    pub fn breach(&self) -> bool {
        matches!(self.fence, FenceState::Breach { .. })
    }

    fn zero(fence: FenceState) -> SafeOutput {
        SafeOutput {
            v: Vec3::zeros(),
            fence,
            applied: Applied {
                invalid_input: true,
                ..Applied::default()
            },
        }
    }
}

fn finite(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// The speed caps: horizontal length at `v_max_h` (direction kept), climb
/// at `v_max_up`, descent at `v_max_down`.
pub fn cap_speed(limits: &Limits, v: Vec3) -> Vec3 {
    let h = cap(Vec3::new(v.x, v.y, 0.0), limits.v_max_h);
    let z = if v.z > 0.0 {
        v.z.min(limits.v_max_down.max(0.0))
    } else {
        v.z.max(-limits.v_max_up.max(0.0))
    };
    let out = Vec3::new(h.x, h.y, z);
    if finite(&out) {
        out
    } else {
        Vec3::zeros()
    }
}

/// The slew limit: `|v_new - v_prev| <= a_max dt`. A `dt` that is zero,
/// negative or NaN allows no change (the previous setpoint is repeated); a
/// `dt` above `dt_max` (a stall) counts as `dt_max`. A non-finite `v_prev`
/// counts as zero; a non-finite `v_new` or `a_max` gives `v_prev`.
pub fn limit_slew(v_new: Vec3, v_prev: Vec3, a_max: f64, dt: f64, dt_max: f64) -> Vec3 {
    let prev = if finite(&v_prev) {
        v_prev
    } else {
        Vec3::zeros()
    };
    let a_ok = a_max.is_finite() && a_max > 0.0;
    if !a_ok || !finite(&v_new) {
        return prev;
    }
    let dt = if dt.is_nan() || dt <= 0.0 {
        0.0
    } else {
        dt.min(if dt_max.is_finite() && dt_max > 0.0 {
            dt_max
        } else {
            0.0
        })
    };
    let out = prev + cap(v_new - prev, a_max * dt);
    if finite(&out) {
        out
    } else {
        prev
    }
}

/// Allowed closing speed on a wall `s` metres away, m/s.
fn envelope(a_max: f64, s: f64) -> f64 {
    if s > 0.0 {
        (2.0 * a_max * s).sqrt()
    } else {
        0.0
    }
}

/// A half-plane `v . n <= b` of horizontal velocities.
#[derive(Debug, Clone, Copy)]
struct HalfPlane {
    n: [f64; 2],
    b: f64,
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// Brings a horizontal velocity into every half-plane: cyclic projections,
/// then, if any is still violated (all bounds here are >= 0 so zero is
/// always allowed), a uniform shrink towards zero.
fn satisfy(mut v: [f64; 2], planes: &[HalfPlane]) -> [f64; 2] {
    for _ in 0..PROJECTION_ROUNDS {
        let mut moved = false;
        for p in planes {
            let excess = dot(v, p.n) - p.b;
            if excess > 0.0 {
                v = [v[0] - excess * p.n[0], v[1] - excess * p.n[1]];
                moved = true;
            }
        }
        if !moved {
            return v;
        }
    }
    let mut t: f64 = 1.0;
    for p in planes {
        let c = dot(v, p.n);
        if c > p.b + TOL && c > 0.0 {
            t = t.min((p.b.max(0.0) / c).max(0.0));
        }
    }
    [v[0] * t, v[1] * t]
}

/// The fence-safe velocity (SPEC 7): caps `v_cmd` to the speed limits,
/// removes the part that would close on any boundary (walls, floor,
/// ceiling) faster than its braking envelope `sqrt(2 a_max s)` (0 at or
/// beyond it; 0 too when the vehicle's current velocity `vel_now` already
/// closes on that boundary faster than the envelope), adds the way back for
/// a vehicle beyond the soft margin, reports a breach beyond the hard
/// margin, and removes any descent below `limits.min_alt`.
///
/// `pos` is the fleet-frame NED position, metres; `vel_now` the vehicle's
/// current NED velocity and `v_cmd` the field's command, m/s. Without a
/// fence only the caps and the minimum altitude apply. Any non-finite input
/// or unusable limit gives a zero velocity with `invalid_input` set.
pub fn make_safe(
    fence: Option<&Fence>,
    limits: &Limits,
    pos: Vec3,
    vel_now: Vec3,
    v_cmd: Vec3,
) -> SafeOutput {
    let state = fence
        .map(|f| state_of(f, &pos))
        .unwrap_or(FenceState::NoFence);
    if !(finite(&pos) && finite(&vel_now) && finite(&v_cmd) && limits.usable()) {
        return SafeOutput::zero(state);
    }
    let mut applied = Applied::default();
    let capped = cap_speed(limits, v_cmd);
    applied.speed_cap = capped != v_cmd;
    let mut v = capped;
    if let Some(f) = fence {
        v = fence_velocity(f, limits, &pos, &vel_now, v, &mut applied);
    }
    if let Some(min_alt) = limits.min_alt {
        // +down is a descent.
        if -pos.z < min_alt && v.z > 0.0 {
            v.z = 0.0;
            applied.min_alt = true;
        }
    }
    // The way back and the vertical return stay within the caps too.
    let v = cap_speed(limits, v);
    if !finite(&v) {
        return SafeOutput::zero(state);
    }
    SafeOutput {
        v,
        fence: state,
        applied,
    }
}

fn state_of(f: &Fence, pos: &Vec3) -> FenceState {
    let d = f.signed_distance(pos);
    let m = f.margins();
    if d.is_nan() {
        FenceState::Unknown
    } else if d >= 0.0 {
        FenceState::Inside { margin: d }
    } else if -d <= m.soft {
        FenceState::Outside { by: -d }
    } else if -d <= m.hard {
        FenceState::Returning { by: -d }
    } else {
        FenceState::Breach { by: -d }
    }
}

fn fence_velocity(
    f: &Fence,
    limits: &Limits,
    pos: &Vec3,
    vel_now: &Vec3,
    v: Vec3,
    applied: &mut Applied,
) -> Vec3 {
    let a = limits.a_max;
    let m = f.margins();
    let mut h = [v.x, v.y];
    let hv_now = [vel_now.x, vel_now.y];

    // Horizontal.
    let Some(wall) = f.horizontal(pos.x, pos.y) else {
        return Vec3::zeros();
    };
    let n_out = [wall.normal.x, wall.normal.y];
    if -wall.distance > m.soft {
        // Well outside: back in, at least at the return speed, along the
        // nearest boundary's inward normal; the tangential part shrinks so
        // that the whole stays within the horizontal cap.
        applied.returning = true;
        let c = dot(h, n_out);
        let t = [h[0] - c * n_out[0], h[1] - c * n_out[1]];
        let c_new = c.min(-m.return_speed).max(-limits.v_max_h);
        let room = (limits.v_max_h * limits.v_max_h - c_new * c_new)
            .max(0.0)
            .sqrt();
        let t_len = t[0].hypot(t[1]);
        let k = if t_len > room { room / t_len } else { 1.0 };
        let out = [c_new * n_out[0] + k * t[0], c_new * n_out[1] + k * t[1]];
        if out != h {
            applied.fence = true;
        }
        h = out;
    } else {
        // Inside, on the boundary, or just outside (within the soft margin).
        // Every wall within reach of the faster of the command and the
        // current velocity bounds the closing speed. Just outside, the walls
        // are seen from the nearest boundary point (so a vehicle that slid a
        // little out along one wall still brakes for the next), and nothing
        // further out is allowed.
        let speed = (h[0].hypot(h[1])).max(hv_now[0].hypot(hv_now[1]));
        let reach = speed * speed / (2.0 * a) + 1e-6;
        let (qn, qe) = if wall.distance < 0.0 {
            (
                pos.x + wall.distance * n_out[0],
                pos.y + wall.distance * n_out[1],
            )
        } else {
            (pos.x, pos.y)
        };
        let mut walls: Vec<Wall> = Vec::new();
        let have_walls = f.walls_within(qn, qe, reach, &mut walls);
        if wall.distance < 0.0 {
            walls.push(Wall {
                distance: 0.0,
                normal: n_out,
            });
        }
        if have_walls || wall.distance < 0.0 {
            let planes: Vec<HalfPlane> = walls
                .iter()
                .map(|w| {
                    let u = envelope(a, w.distance);
                    let closing_now = dot(hv_now, w.normal);
                    let allowed = if closing_now > u + TOL && u > 0.0 {
                        applied.overspeed = true;
                        0.0
                    } else {
                        u
                    };
                    // Never more outward than the command itself had.
                    let b = allowed.min(dot(h, w.normal).max(0.0));
                    HalfPlane { n: w.normal, b }
                })
                .collect();
            let out = satisfy(h, &planes);
            if out != h {
                applied.fence = true;
            }
            h = out;
        } else if let Some(r) = f.radius() {
            // At the very centre of a cylinder every direction is outward.
            let u = envelope(a, r);
            let len = h[0].hypot(h[1]);
            if len > u {
                h = [h[0] * u / len, h[1] * u / len];
                applied.fence = true;
            }
        }
    }

    // Vertical: +down closes on the floor, -down on the ceiling.
    let alt = -pos.z;
    let mut z = v.z;
    let floor_s = alt - f.floor_alt();
    let ceiling_s = f.ceiling_alt() - alt;
    z = vertical(z, vel_now.z, floor_s, a, m.soft, m.return_speed, applied);
    z = -vertical(
        -z,
        -vel_now.z,
        ceiling_s,
        a,
        m.soft,
        m.return_speed,
        applied,
    );
    Vec3::new(h[0], h[1], z)
}

/// One vertical boundary `s` metres away (negative: beyond it), with `w`
/// the commanded and `w_now` the current closing speed on it.
fn vertical(
    w: f64,
    w_now: f64,
    s: f64,
    a: f64,
    soft: f64,
    return_speed: f64,
    applied: &mut Applied,
) -> f64 {
    if s == f64::INFINITY {
        return w;
    }
    let bound = if s > 0.0 {
        let u = envelope(a, s);
        if w_now > u + TOL {
            applied.overspeed = true;
            0.0
        } else {
            u
        }
    } else if -s > soft {
        applied.returning = true;
        -return_speed
    } else {
        0.0
    };
    if w > bound {
        // Only the closing part is ever cut; the return lowers the bound
        // below zero only when the vehicle is beyond the soft margin.
        let out = if bound >= 0.0 { bound.min(w) } else { bound };
        if out != w {
            applied.fence = true;
        }
        out
    } else {
        w
    }
}

/// The whole filter of one tick, in this order: speed caps, the slew limit
/// against the previous setpoint (`v_prev`, or the vehicle's current
/// velocity for the first one), then [`make_safe`]. The fence and the
/// minimum altitude come last, so they win over the slew limit: a cut
/// towards a boundary is never delayed by it (it may change the setpoint
/// faster than `a_max`; it only ever removes motion towards a boundary),
/// and the way back in starts at once at `return_speed`.
///
/// `dt` is the time since the previous setpoint, seconds (guarded as in
/// [`limit_slew`]).
pub fn filter(
    fence: Option<&Fence>,
    limits: &Limits,
    pos: Vec3,
    vel_now: Vec3,
    v_cmd: Vec3,
    v_prev: Option<Vec3>,
    dt: f64,
) -> SafeOutput {
    if !finite(&v_cmd) || !limits.usable() {
        return make_safe(fence, limits, pos, vel_now, Vec3::new(f64::NAN, 0.0, 0.0));
    }
    let capped = cap_speed(limits, v_cmd);
    let prev = v_prev.unwrap_or(vel_now);
    let slewed = limit_slew(capped, prev, limits.a_max, dt, limits.dt_max);
    let mut out = make_safe(fence, limits, pos, vel_now, slewed);
    out.applied.speed_cap |= capped != v_cmd;
    out.applied.slew = slewed != capped;
    out
}

/// [`filter`] with the previous setpoint kept: one per vehicle, sans-IO
/// (the time since the last call is passed in).
#[derive(Debug, Clone)]
pub struct SafetyFilter {
    fence: Option<Fence>,
    limits: Limits,
    prev: Option<Vec3>,
}

impl SafetyFilter {
    /// A filter with no previous setpoint.
    pub fn new(fence: Option<Fence>, limits: Limits) -> SafetyFilter {
        SafetyFilter {
            fence,
            limits,
            prev: None,
        }
    }

    /// Forget the previous setpoint (when the vehicle stops taking ours:
    /// released, held, link lost). The next one slews from its velocity.
    pub fn reset(&mut self) {
        self.prev = None;
    }

    /// The fence, if any.
    pub fn fence(&self) -> Option<&Fence> {
        self.fence.as_ref()
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// One tick: `dt` seconds since the previous call, fleet-frame `pos`
    /// (metres), current velocity and field command (NED m/s).
    pub fn apply(&mut self, dt: f64, pos: Vec3, vel_now: Vec3, v_cmd: Vec3) -> SafeOutput {
        let out = filter(
            self.fence.as_ref(),
            &self.limits,
            pos,
            vel_now,
            v_cmd,
            self.prev,
            dt,
        );
        self.prev = Some(out.v);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn usable_agrees_with_validate() {
        let good = Limits::default();
        assert!(good.usable() && good.validate().is_empty());
        let bads = [
            Limits {
                v_max_h: 0.0,
                ..good
            },
            Limits {
                v_max_up: f64::NAN,
                ..good
            },
            Limits {
                v_max_down: -1.0,
                ..good
            },
            Limits {
                a_max: f64::INFINITY,
                ..good
            },
            Limits {
                dt_max: 0.0,
                ..good
            },
            Limits {
                min_alt: Some(f64::NAN),
                ..good
            },
        ];
        for b in bads {
            assert!(!b.usable(), "{b:?}");
            assert_eq!(b.validate().len(), 1, "{b:?}");
        }
    }
}
