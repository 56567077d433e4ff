//! Putting the parts together: gain, feedforward, the speed cap and the
//! collision-first budget (SPEC 1.5, 1.7 and 7).

use super::{pair_push, AvoidTerm, Axis, Dispersion, Shape, Vec3};

/// Every parameter the field needs, already resolved (`r_spacing` is a
/// number here: `"auto"` is turned into one by the caller for the current
/// team size).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldParams {
    /// The band.
    pub shape: Shape,
    /// Collision radius between two agents, metres.
    pub dr_avoid: f64,
    /// Dispersion radius between two agents, metres.
    pub r_spacing: f64,
    /// m/s per unit of field.
    pub gain: f64,
    /// Speed cap, m/s.
    pub v_max: f64,
    /// How the dispersion part enters the command.
    pub dispersion: Dispersion,
    /// Add the centre's velocity to every command (SPEC 1.7).
    pub feedforward: bool,
    /// Give the collision part first claim on the speed budget (SPEC 7).
    pub avoid_priority: bool,
    /// The axis held at the centre's value in a planar run, if any.
    pub held: Option<Axis>,
}

/// A silent peer that is still avoided (SPEC 3.3): collision part only,
/// with its own radius in place of `dr_avoid`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// The silent vehicle's id.
    pub id: u32,
    /// Its last known position (fleet frame, NED metres).
    pub pos: Vec3,
    /// Its current collision radius, metres.
    pub radius: f64,
}

/// One agent's view of the world at one instant.
#[derive(Debug, Clone, Copy)]
pub struct AgentInput<'a> {
    /// The agent's id (ties between coincident agents are broken by it).
    pub id: u32,
    /// Its position (fleet frame, NED metres).
    pub pos: Vec3,
    /// The formation centre (fleet frame, NED metres).
    pub centre: Vec3,
    /// The centre's velocity, m/s (used only with feedforward).
    pub centre_velocity: Vec3,
    /// The other agents, in any order (ascending id is cheapest); an entry
    /// with the agent's own id is skipped. Agents out of reach may be
    /// included or left out: they contribute nothing either way.
    pub others: &'a [(u32, Vec3)],
    /// Obstacles, in any order.
    pub obstacles: &'a [Obstacle],
}

/// The field's parts for one agent, for logging and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terms {
    /// Weighted distance from the centre.
    pub r: f64,
    /// Band direction (unit, away from the centre).
    pub u: Vec3,
    /// `W(r) u`.
    pub band: Vec3,
    /// `C`: the sum of collision parts (obstacles included).
    pub collision: Vec3,
    /// `D'`: the dispersion as used (`D` or its tangent part `D_t`).
    pub dispersion: Vec3,
    /// The command, m/s, finite and capped at `v_max`.
    pub v: Vec3,
}

/// Scale `v` down to length `limit` if it is longer, keeping its direction
/// (SPEC 1.5, fixing (3.20)). A non-positive limit gives zero.
pub fn cap(v: Vec3, limit: f64) -> Vec3 {
    if limit <= 0.0 || limit.is_nan() {
        return Vec3::zeros();
    }
    let n = v.norm();
    if n > limit {
        v * (limit / n)
    } else {
        v
    }
}

fn finite(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// The command for one agent (SPEC 1.5), with its parts.
///
/// Non-finite inputs give a zero command: a NaN never reaches a setpoint.
/// The other agents and obstacles may come in any order: their pushes are
/// summed in ascending id order, so the result is the same bits whatever
/// the order or the neighbour search (SPEC section 0).
pub fn agent_command(params: &FieldParams, input: &AgentInput<'_>) -> Terms {
    agent_command_with(params, input, &mut Vec::new())
}

/// [`agent_command`] with a caller-owned scratch buffer, so that a fleet
/// tick allocates nothing per agent.
pub fn agent_command_with(
    params: &FieldParams,
    input: &AgentInput<'_>,
    scratch: &mut Vec<(u32, AvoidTerm)>,
) -> Terms {
    let d = input.pos - input.centre;
    let shape = &params.shape;
    let r = shape.weighted_distance(&d);
    let u = shape.band_direction(&d, params.held);
    let band = shape.w(r) * u;

    scratch.clear();
    for (other_id, q) in input.others {
        if *other_id == input.id || !finite(q) {
            continue;
        }
        if let Some(t) = pair_push(
            input.id,
            &input.pos,
            *other_id,
            q,
            params.dr_avoid,
            params.r_spacing,
            params.held,
        ) {
            scratch.push((*other_id, t));
        }
    }
    for ob in input.obstacles {
        if ob.id == input.id || !finite(&ob.pos) || !ob.radius.is_finite() {
            continue;
        }
        if let Some(t) = pair_push(
            input.id,
            &input.pos,
            ob.id,
            &ob.pos,
            ob.radius,
            0.0,
            params.held,
        ) {
            scratch.push((ob.id, t));
        }
    }
    if !scratch.is_sorted_by_key(|(id, _)| *id) {
        // Ties (one id given twice) are ordered by the push itself, so the
        // sum does not depend on the input order either.
        scratch.sort_by(|(a, ta), (b, tb)| a.cmp(b).then_with(|| term_key(ta).cmp(&term_key(tb))));
    }
    let mut collision = Vec3::zeros();
    let mut dispersion = Vec3::zeros();
    for (_, t) in scratch.iter() {
        collision += t.collision;
        dispersion += t.dispersion;
    }
    if params.dispersion == Dispersion::Surface {
        dispersion -= dispersion.dot(&u) * u;
    }

    let ff = if params.feedforward {
        input.centre_velocity
    } else {
        Vec3::zeros()
    };
    let v = if params.avoid_priority {
        let vc = cap(params.gain * collision, params.v_max);
        let rest = cap(
            params.gain * (band + dispersion) + ff,
            params.v_max - vc.norm(),
        );
        vc + rest
    } else {
        cap(
            params.gain * (band + collision + dispersion) + ff,
            params.v_max,
        )
    };
    let inputs_ok = finite(&input.pos) && finite(&input.centre) && finite(&input.centre_velocity);
    let v = if inputs_ok && finite(&v) {
        v
    } else {
        Vec3::zeros()
    };
    Terms {
        r,
        u,
        band,
        collision,
        dispersion,
        v,
    }
}

fn term_key(t: &AvoidTerm) -> [u64; 6] {
    let c = &t.collision;
    let d = &t.dispersion;
    [
        c.x.to_bits(),
        c.y.to_bits(),
        c.z.to_bits(),
        d.x.to_bits(),
        d.y.to_bits(),
        d.z.to_bits(),
    ]
}

/// The command for every agent of a fleet (SPEC 1.5). `agents` are
/// `(id, position)` in the fleet frame (NED metres), in ascending id order;
/// `centre` in NED metres, `centre_velocity` in m/s; the result is in the
/// order of `agents`.
///
/// Uses the grid neighbour search ([`super::FleetGrid`]) from
/// [`super::GRID_MIN_AGENTS`] agents on and the naive sum below that; both
/// give the same bits (SPEC section 0).
pub fn fleet_tick(
    params: &FieldParams,
    agents: &[(u32, Vec3)],
    centre: Vec3,
    centre_velocity: Vec3,
    obstacles: &[Obstacle],
) -> Vec<Terms> {
    if agents.len() < super::GRID_MIN_AGENTS {
        fleet_tick_naive(params, agents, centre, centre_velocity, obstacles)
    } else {
        super::fleet_tick_grid(params, agents, centre, centre_velocity, obstacles)
    }
}

/// The command for every agent of a fleet, by the naive neighbour sum
/// (every agent considers every other and every obstacle): O(N^2), the
/// reference the grid search is tested against. Arguments and result as
/// [`fleet_tick`].
pub fn fleet_tick_naive(
    params: &FieldParams,
    agents: &[(u32, Vec3)],
    centre: Vec3,
    centre_velocity: Vec3,
    obstacles: &[Obstacle],
) -> Vec<Terms> {
    let mut scratch = Vec::new();
    agents
        .iter()
        .map(|(id, pos)| {
            agent_command_with(
                params,
                &AgentInput {
                    id: *id,
                    pos: *pos,
                    centre,
                    centre_velocity,
                    others: agents,
                    obstacles,
                },
                &mut scratch,
            )
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn params() -> FieldParams {
        FieldParams {
            shape: Shape {
                r_star: 80.0,
                gamma: 1.0,
                lambda: 0.7,
                dr_in: 5.0,
                dr_out: 5.0,
            },
            dr_avoid: 5.0,
            r_spacing: 95.0,
            gain: 1.0,
            v_max: 2.0,
            dispersion: Dispersion::Thesis,
            feedforward: false,
            avoid_priority: false,
            held: None,
        }
    }

    fn alone(p: &FieldParams, pos: Vec3) -> Terms {
        agent_command(
            p,
            &AgentInput {
                id: 1,
                pos,
                centre: Vec3::zeros(),
                centre_velocity: Vec3::zeros(),
                others: &[],
                obstacles: &[],
            },
        )
    }

    #[test]
    fn cap_keeps_direction() {
        let v = Vec3::new(3.0, 4.0, 12.0);
        let c = cap(v, 2.0);
        assert!((c.norm() - 2.0).abs() < 1e-15);
        assert!((c.normalize() - v.normalize()).norm() < 1e-15);
        assert_eq!(cap(Vec3::new(0.1, 0.0, 0.0), 2.0), Vec3::new(0.1, 0.0, 0.0));
        assert_eq!(cap(v, 0.0), Vec3::zeros());
        assert_eq!(cap(v, -1.0), Vec3::zeros());
    }

    #[test]
    fn band_field_points_into_the_band() {
        let p = params();
        // Outside: towards the centre, |v| = gain * S_minus (below the cap).
        let t = alone(&p, Vec3::new(100.0, 0.0, 0.0));
        assert!((t.v - Vec3::new(-15.0 / 80.0, 0.0, 0.0)).norm() < 1e-15);
        // Inside: away from it.
        let t = alone(&p, Vec3::new(0.0, 30.0, 0.0));
        assert!((t.v - Vec3::new(0.0, 45.0 / 80.0, 0.0)).norm() < 1e-15);
        // In the band: nothing.
        let t = alone(&p, Vec3::new(0.0, 0.0, 80.0 / 0.7));
        assert_eq!(t.v, Vec3::zeros());
        // At the centre: along north.
        let t = alone(&p, Vec3::zeros());
        assert!((t.v - Vec3::new(75.0 / 80.0, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn command_is_capped_at_v_max() {
        let p = params();
        let t = alone(&p, Vec3::new(1000.0, 1000.0, 0.0));
        assert!((t.v.norm() - 2.0).abs() < 1e-12);
        assert!((t.v.normalize() + t.u).norm() < 1e-12);
    }

    #[test]
    fn gain_scales_the_field() {
        let mut p = params();
        p.gain = 3.0;
        let t = alone(&p, Vec3::new(100.0, 0.0, 0.0));
        assert!((t.v.x + 3.0 * 15.0 / 80.0).abs() < 1e-15);
    }

    #[test]
    fn surface_dispersion_is_tangent() {
        let mut p = params();
        p.dispersion = Dispersion::Surface;
        let pos = Vec3::new(60.0, 40.0, 20.0);
        let others = [
            (2, Vec3::new(20.0, 10.0, 50.0)),
            (3, Vec3::new(70.0, 0.0, 0.0)),
        ];
        let t = agent_command(
            &p,
            &AgentInput {
                id: 1,
                pos,
                centre: Vec3::zeros(),
                centre_velocity: Vec3::zeros(),
                others: &others,
                obstacles: &[],
            },
        );
        assert!(t.dispersion.norm() > 1e-3);
        assert!(t.dispersion.dot(&t.u).abs() < 1e-12);
        // It is D minus its normal part.
        p.dispersion = Dispersion::Thesis;
        let full = agent_command(
            &p,
            &AgentInput {
                id: 1,
                pos,
                centre: Vec3::zeros(),
                centre_velocity: Vec3::zeros(),
                others: &others,
                obstacles: &[],
            },
        );
        let expect = full.dispersion - full.dispersion.dot(&full.u) * full.u;
        assert!((t.dispersion - expect).norm() < 1e-12);
    }

    #[test]
    fn feedforward_adds_the_centre_velocity_before_the_cap() {
        let mut p = params();
        p.feedforward = true;
        let in_band = Vec3::new(80.0, 0.0, 0.0);
        let c_dot = Vec3::new(0.0, 0.5, 0.0);
        let mk = |p: &FieldParams, cd: Vec3| {
            agent_command(
                p,
                &AgentInput {
                    id: 1,
                    pos: in_band,
                    centre: Vec3::zeros(),
                    centre_velocity: cd,
                    others: &[],
                    obstacles: &[],
                },
            )
        };
        assert_eq!(mk(&p, c_dot).v, c_dot);
        assert!((mk(&p, Vec3::new(0.0, 5.0, 0.0)).v.norm() - 2.0).abs() < 1e-12);
        p.feedforward = false;
        assert_eq!(mk(&p, c_dot).v, Vec3::zeros());
    }

    #[test]
    fn avoid_priority_keeps_the_collision_share() {
        let mut p = params();
        p.avoid_priority = true;
        // Far outside the band (field wants full speed inwards, -north) and
        // another agent 1 m to the south (collision pushes north).
        let pos = Vec3::new(1000.0, 0.0, 0.0);
        let others = [(2, Vec3::new(999.0, 0.0, 0.0))];
        let input = AgentInput {
            id: 1,
            pos,
            centre: Vec3::zeros(),
            centre_velocity: Vec3::zeros(),
            others: &others,
            obstacles: &[],
        };
        let t = agent_command(&p, &input);
        // Collision part: (10 - 1)/5 = 1.8 north, capped at 2: kept whole; the
        // band gets what is left of the budget, 0.2, southwards.
        assert!((t.v.x - (1.8 - 0.2)).abs() < 1e-12, "{:?}", t.v);
        assert!(t.v.norm() <= p.v_max + 1e-12);
        // Without priority the band's pull and the push simply add, then cap.
        p.avoid_priority = false;
        let t = agent_command(&p, &input);
        let band = -(1000.0 - 85.0) / 80.0;
        assert!((t.v.x - cap(Vec3::new(band + 1.8, 0.0, 0.0), 2.0).x).abs() < 1e-12);
    }

    #[test]
    fn obstacles_repel_with_their_radius_and_no_dispersion() {
        let p = params();
        let pos = Vec3::new(80.0, 0.0, 0.0);
        let obstacles = [Obstacle {
            id: 5,
            pos: Vec3::new(80.0, 7.0, 0.0),
            radius: 10.0,
        }];
        let t = agent_command(
            &p,
            &AgentInput {
                id: 1,
                pos,
                centre: Vec3::zeros(),
                centre_velocity: Vec3::zeros(),
                others: &[],
                obstacles: &obstacles,
            },
        );
        assert!((t.collision - Vec3::new(0.0, -(20.0 - 7.0) / 10.0, 0.0)).norm() < 1e-15);
        assert_eq!(t.dispersion, Vec3::zeros());
        // The same vehicle 20 m away (beyond the radius, within r_spacing) does nothing.
        let far = [Obstacle {
            pos: Vec3::new(80.0, 20.0, 0.0),
            ..obstacles[0]
        }];
        let t = agent_command(
            &p,
            &AgentInput {
                id: 1,
                pos,
                centre: Vec3::zeros(),
                centre_velocity: Vec3::zeros(),
                others: &[],
                obstacles: &far,
            },
        );
        assert_eq!(t.v, Vec3::zeros());
    }

    #[test]
    fn non_finite_inputs_give_a_zero_command() {
        let p = params();
        let t = alone(&p, Vec3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(t.v, Vec3::zeros());
        let others = [(2, Vec3::new(f64::INFINITY, 0.0, 0.0))];
        let t = agent_command(
            &p,
            &AgentInput {
                id: 1,
                pos: Vec3::new(80.0, 0.0, 0.0),
                centre: Vec3::zeros(),
                centre_velocity: Vec3::new(0.0, f64::NAN, 0.0),
                others: &others,
                obstacles: &[],
            },
        );
        assert_eq!(t.v, Vec3::zeros());
    }

    #[test]
    fn fleet_tick_skips_the_agent_itself() {
        let p = params();
        let agents = [
            (1, Vec3::new(80.0, 0.0, 0.0)),
            (2, Vec3::new(80.0, 3.0, 0.0)),
        ];
        let out = fleet_tick(&p, &agents, Vec3::zeros(), Vec3::zeros(), &[]);
        assert_eq!(out.len(), 2);
        // Symmetric pair, opposite pushes.
        assert!((out[0].collision + out[1].collision).norm() < 1e-15);
        assert!(out[0].collision.y < 0.0);
    }
}
