//! Property tests of the field's invariants (SPEC section 1): finite,
//! capped, zero in the empty strict band, independent of neighbour order.
#![allow(clippy::unwrap_used)]

use formationd::field::{
    agent_command, AgentInput, Axis, Dispersion, FieldParams, Obstacle, Shape, Vec3,
};
use proptest::prelude::*;

fn coord() -> impl Strategy<Value = f64> {
    prop_oneof![-500.0..500.0f64, -1e-6..1e-6f64, Just(0.0), -1e7..1e7f64,]
}

fn vec3() -> impl Strategy<Value = Vec3> {
    (coord(), coord(), coord()).prop_map(|(a, b, c)| Vec3::new(a, b, c))
}

prop_compose! {
    fn params()(
        r_star in 1.0..200.0f64,
        gamma in 0.2..5.0f64,
        lambda in 0.2..5.0f64,
        din in 0.01..0.9f64,
        dout in 0.01..50.0f64,
        dr_avoid in 0.1..20.0f64,
        extra in 0.01..100.0f64,
        gain in 0.01..10.0f64,
        v_max in 0.01..20.0f64,
        surface in any::<bool>(),
        feedforward in any::<bool>(),
        avoid_priority in any::<bool>(),
        held in prop_oneof![Just(None), Just(Some(Axis::North)), Just(Some(Axis::East)), Just(Some(Axis::Down))],
    ) -> FieldParams {
        FieldParams {
            shape: Shape { r_star, gamma, lambda, dr_in: din * r_star, dr_out: dout },
            dr_avoid,
            r_spacing: dr_avoid + extra,
            gain,
            v_max,
            dispersion: if surface { Dispersion::Surface } else { Dispersion::Thesis },
            feedforward,
            avoid_priority,
            held,
        }
    }
}

fn others() -> impl Strategy<Value = Vec<(u32, Vec3)>> {
    prop::collection::vec((2u32..40, vec3()), 0..12).prop_map(|mut v| {
        // Distinct ids, as in a real fleet.
        v.sort_by_key(|(id, _)| *id);
        v.dedup_by_key(|(id, _)| *id);
        v
    })
}

fn obstacles() -> impl Strategy<Value = Vec<Obstacle>> {
    prop::collection::vec((40u32..60, vec3(), 0.1..30.0f64), 0..4).prop_map(|v| {
        let mut v: Vec<Obstacle> = v
            .into_iter()
            .map(|(id, pos, radius)| Obstacle { id, pos, radius })
            .collect();
        v.sort_by_key(|o| o.id);
        v.dedup_by_key(|o| o.id);
        v
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn command_is_finite_and_capped(
        p in params(), pos in vec3(), centre in vec3(), cdot in vec3(),
        others in others(), obstacles in obstacles(),
    ) {
        let t = agent_command(&p, &AgentInput {
            id: 1, pos, centre, centre_velocity: cdot, others: &others, obstacles: &obstacles,
        });
        prop_assert!(t.v.iter().all(|x| x.is_finite()), "{:?}", t.v);
        prop_assert!(t.v.norm() <= p.v_max * (1.0 + 1e-12), "|v| = {} > {}", t.v.norm(), p.v_max);
    }

    #[test]
    fn non_finite_positions_never_give_a_non_finite_command(
        p in params(), pos in vec3(), which in 0usize..3,
        bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)],
        others in others(),
    ) {
        let mut poisoned = others.clone();
        poisoned.push((99, Vec3::new(bad, 0.0, 0.0)));
        let mut own = pos;
        own[which] = bad;
        for (pos, others) in [(own, &others), (pos, &poisoned)] {
            let t = agent_command(&p, &AgentInput {
                id: 1, pos, centre: Vec3::zeros(), centre_velocity: Vec3::zeros(),
                others, obstacles: &[],
            });
            prop_assert!(t.v.iter().all(|x| x.is_finite()));
            prop_assert!(t.v.norm() <= p.v_max * (1.0 + 1e-12));
        }
    }

    #[test]
    fn zero_command_in_the_strict_band_with_no_neighbour_in_reach(
        p in params(),
        dir in (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64),
        frac in 0.0..=1.0f64,
        centre in (-100.0..100.0f64, -100.0..100.0f64, -100.0..100.0f64),
        far in prop::collection::vec((2u32..30, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 0..6),
    ) {
        let mut p = p;
        p.feedforward = false;
        let centre = Vec3::new(centre.0, centre.1, centre.2);
        let mut d = Vec3::new(dir.0, dir.1, dir.2);
        if let Some(axis) = p.held { d[axis.index()] = 0.0; }
        prop_assume!(d.norm() > 1e-3);
        // Scale d onto the level surface r = target inside the strict band,
        // kept off its edges by a hair of rounding.
        let shape = p.shape;
        let lo = shape.r_in() * (1.0 + 1e-9);
        let hi = shape.r_out() * (1.0 - 1e-9);
        let target = lo + frac * (hi - lo);
        let d = d * (target / shape.weighted_distance(&d));
        let pos = centre + d;
        prop_assume!(shape.in_strict_band(shape.weighted_distance(&d)));
        // Others well beyond r_spacing.
        let reach = p.r_spacing.max(p.dr_avoid);
        let others: Vec<(u32, Vec3)> = far.iter().map(|(id, a, b, c)| {
            let v = Vec3::new(*a, *b, *c + 2.0);
            (*id, pos + v.normalize() * (reach * 1.5 + 1.0))
        }).collect();
        let t = agent_command(&p, &AgentInput {
            id: 1, pos, centre, centre_velocity: Vec3::zeros(), others: &others, obstacles: &[],
        });
        prop_assert_eq!(t.v, Vec3::zeros());
    }

    #[test]
    fn order_of_the_other_agents_does_not_matter(
        p in params(), pos in vec3(), centre in vec3(),
        others in others(), obstacles in obstacles(), seed in any::<u64>(),
    ) {
        let input = |o: &[(u32, Vec3)], ob: &[Obstacle]| agent_command(&p, &AgentInput {
            id: 1, pos, centre, centre_velocity: Vec3::zeros(), others: o, obstacles: ob,
        });
        let sorted = input(&others, &obstacles);
        // A deterministic shuffle from the seed.
        let mut shuffled = others.clone();
        let mut obs = obstacles.clone();
        let mut s = seed | 1;
        for i in (1..shuffled.len()).rev() {
            s ^= s << 13; s ^= s >> 7; s ^= s << 17;
            shuffled.swap(i, (s % (i as u64 + 1)) as usize);
        }
        obs.reverse();
        let t = input(&shuffled, &obs);
        prop_assert_eq!(t.v.map(f64::to_bits), sorted.v.map(f64::to_bits));
        prop_assert_eq!(t.collision.map(f64::to_bits), sorted.collision.map(f64::to_bits));
    }

    #[test]
    fn surface_dispersion_has_no_normal_part(
        p in params(), pos in vec3(), others in others(),
    ) {
        let mut p = p;
        p.dispersion = Dispersion::Surface;
        let t = agent_command(&p, &AgentInput {
            id: 1, pos, centre: Vec3::zeros(), centre_velocity: Vec3::zeros(), others: &others, obstacles: &[],
        });
        prop_assert!(t.dispersion.dot(&t.u).abs() <= 1e-9 * (1.0 + t.dispersion.norm() * others.len() as f64));
    }
}
