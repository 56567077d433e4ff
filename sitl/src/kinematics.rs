//! The point-mass multirotor model: first-order velocity tracking with an
//! acceleration limit and speed limits, the ground at down = 0 and a landed
//! state.
//!
//! Frame: the vehicle's own local NED (north, east, down) in metres around
//! its estimator origin; velocities in m/s in the same frame. Down is
//! positive, so "up" speeds are negative `vel[2]`.

use std::time::Duration;

/// Kinematic limits and the physics rate of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// Time constant of the first-order velocity response, seconds (> 0).
    pub time_constant_s: f64,
    /// Largest acceleration, m/s^2 (> 0).
    pub accel_limit: f64,
    /// Largest horizontal speed, m/s.
    pub max_speed_h: f64,
    /// Largest climb rate, m/s (up).
    pub max_climb: f64,
    /// Largest descent rate, m/s (down).
    pub max_descent: f64,
    /// Fixed physics rate, Hz (> 0).
    pub physics_hz: f64,
}

impl Default for Kinematics {
    fn default() -> Self {
        Self {
            time_constant_s: 0.3,
            accel_limit: 5.0,
            max_speed_h: 12.0,
            max_climb: 3.0,
            max_descent: 1.5,
            physics_hz: 100.0,
        }
    }
}

impl Kinematics {
    /// The fixed physics step. Falls back to 10 ms for a non-positive or
    /// non-finite rate, and is kept within 1 ms ..= 1 s.
    pub fn step(&self) -> Duration {
        if self.physics_hz.is_finite() && self.physics_hz > 0.0 {
            Duration::from_secs_f64((1.0 / self.physics_hz).clamp(0.001, 1.0))
        } else {
            Duration::from_millis(10)
        }
    }

    /// Clamp a velocity command to the speed limits (horizontal magnitude
    /// kept in direction; vertical clamped separately).
    pub fn clamp_velocity(&self, v: [f64; 3]) -> [f64; 3] {
        let h = (v[0] * v[0] + v[1] * v[1]).sqrt();
        let scale = if h > self.max_speed_h && h > 0.0 {
            self.max_speed_h / h
        } else {
            1.0
        };
        [
            v[0] * scale,
            v[1] * scale,
            v[2].clamp(-self.max_climb, self.max_descent),
        ]
    }
}

/// Position and velocity of the simulated body.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Body {
    /// Position, local NED metres.
    pub pos: [f64; 3],
    /// Velocity, local NED m/s.
    pub vel: [f64; 3],
    /// Heading, radians clockwise from north, in (-pi, pi].
    pub yaw: f64,
}

/// Below this height (metres) with no upward speed the body counts as on
/// the ground.
pub const GROUND_EPS_M: f64 = 0.02;

impl Body {
    /// True when the body rests on the ground (down within
    /// [`GROUND_EPS_M`] of 0 and not climbing).
    pub fn on_ground(&self) -> bool {
        self.pos[2] >= -GROUND_EPS_M && self.vel[2] >= -0.05
    }

    /// Height above the ground, metres (up positive).
    pub fn height(&self) -> f64 {
        -self.pos[2]
    }

    /// Advance by `dt` seconds towards the velocity command `cmd` (local NED,
    /// m/s; non-finite components are treated as 0). On the ground the body
    /// cannot slide: horizontal motion starts only once it has left the
    /// ground. The ground at down = 0 is never passed.
    pub fn step(&mut self, kin: &Kinematics, cmd: [f64; 3], dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let cmd = kin.clamp_velocity(cmd.map(|c| if c.is_finite() { c } else { 0.0 }));
        let tau = if kin.time_constant_s.is_finite() && kin.time_constant_s > 1e-6 {
            kin.time_constant_s
        } else {
            1e-6
        };
        let alpha = (dt / tau).min(1.0);
        let mut dv = [0.0; 3];
        for (k, d) in dv.iter_mut().enumerate() {
            *d = (cmd[k] - self.vel[k]) * alpha;
        }
        let dv_norm = (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]).sqrt();
        let dv_max = kin.accel_limit.max(0.0) * dt;
        if dv_norm > dv_max && dv_norm > 0.0 {
            let s = dv_max / dv_norm;
            dv.iter_mut().for_each(|d| *d *= s);
        }
        for (k, d) in dv.iter().enumerate() {
            self.vel[k] += d;
        }
        let grounded = self.on_ground();
        if grounded && self.vel[2] >= 0.0 {
            // Resting on the ground (settled within GROUND_EPS_M): no
            // sliding, no sinking.
            self.vel = [0.0, 0.0, 0.0];
            self.pos[2] = 0.0;
        } else if grounded {
            // Lifting off: vertical first; no horizontal motion on the skids.
            self.vel[0] = 0.0;
            self.vel[1] = 0.0;
        }
        for k in 0..3 {
            self.pos[k] += self.vel[k] * dt;
        }
        if self.pos[2] > 0.0 {
            self.pos[2] = 0.0;
            self.vel = [0.0, 0.0, 0.0];
        }
    }

    /// Turn the heading towards `target` (radians) at most `max_rate` rad/s.
    pub fn turn_towards(&mut self, target: f64, max_rate: f64, dt: f64) {
        if !target.is_finite() {
            return;
        }
        let err = wrap_pi(target - self.yaw);
        let step = max_rate * dt;
        self.yaw = wrap_pi(self.yaw + err.clamp(-step, step));
    }
}

/// Wrap an angle into (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::PI;
    if !a.is_finite() {
        return 0.0;
    }
    let mut x = a % (2.0 * PI);
    if x > PI {
        x -= 2.0 * PI;
    } else if x <= -PI {
        x += 2.0 * PI;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(body: &mut Body, kin: &Kinematics, cmd: [f64; 3], seconds: f64) {
        let dt = kin.step().as_secs_f64();
        let n = (seconds / dt).round() as usize;
        for _ in 0..n {
            body.step(kin, cmd, dt);
        }
    }

    #[test]
    fn ground_is_never_passed_and_stops_the_body() {
        let kin = Kinematics::default();
        let mut b = Body {
            pos: [0.0, 0.0, -1.0],
            ..Body::default()
        };
        run(&mut b, &kin, [0.0, 0.0, 5.0], 5.0);
        assert_eq!(b.pos[2], 0.0);
        assert_eq!(b.vel, [0.0, 0.0, 0.0]);
        assert!(b.on_ground());
    }

    #[test]
    fn on_the_ground_horizontal_commands_do_not_slide() {
        let kin = Kinematics::default();
        let mut b = Body::default();
        run(&mut b, &kin, [3.0, 0.0, 0.0], 2.0);
        assert_eq!(b.pos, [0.0, 0.0, 0.0]);
    }

    #[test]
    fn velocity_tracks_first_order_within_limits() {
        let kin = Kinematics::default();
        let mut b = Body {
            pos: [0.0, 0.0, -10.0],
            ..Body::default()
        };
        let dt = kin.step().as_secs_f64();
        let mut prev = b.vel;
        for _ in 0..600 {
            b.step(&kin, [20.0, 0.0, 0.0], dt);
            let dv = ((b.vel[0] - prev[0]).powi(2) + (b.vel[1] - prev[1]).powi(2)).sqrt();
            assert!(
                dv <= kin.accel_limit * dt + 1e-12,
                "acceleration limit broken: {dv}"
            );
            prev = b.vel;
        }
        // Commanded 20 m/s, capped at max_speed_h.
        assert!(
            (b.vel[0] - kin.max_speed_h).abs() < 1e-3,
            "vel = {:?}",
            b.vel
        );
        // Climb capped.
        run(&mut b, &kin, [0.0, 0.0, -50.0], 8.0);
        assert!((b.vel[2] + kin.max_climb).abs() < 1e-3);
    }

    #[test]
    fn time_constant_governs_small_steps() {
        // A small velocity step (not acceleration limited) reaches 63 % after
        // one time constant (to within the discretisation).
        let kin = Kinematics {
            accel_limit: 1000.0,
            ..Kinematics::default()
        };
        let mut b = Body {
            pos: [0.0, 0.0, -10.0],
            ..Body::default()
        };
        run(&mut b, &kin, [1.0, 0.0, 0.0], kin.time_constant_s);
        assert!((b.vel[0] - 0.632).abs() < 0.03, "vel = {}", b.vel[0]);
    }

    #[test]
    fn non_finite_commands_do_not_move_the_body() {
        let kin = Kinematics::default();
        let mut b = Body {
            pos: [1.0, 2.0, -3.0],
            ..Body::default()
        };
        run(
            &mut b,
            &kin,
            [f64::NAN, f64::INFINITY, f64::NEG_INFINITY],
            1.0,
        );
        assert_eq!(b.pos, [1.0, 2.0, -3.0]);
    }

    #[test]
    fn wrap_pi_wraps() {
        use std::f64::consts::PI;
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5 * PI) + 0.5 * PI).abs() < 1e-12);
        assert_eq!(wrap_pi(f64::NAN), 0.0);
    }
}
