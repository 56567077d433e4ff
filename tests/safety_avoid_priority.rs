//! `avoid_priority` (SPEC 7): the collision part keeps its share of the
//! speed budget, `v = cap(gain C, v_max) + cap(gain (v_band + D'), v_max -
//! |cap(gain C, v_max)|)`: the collision share is never above the cap and
//! is kept whole, and the band (with dispersion) only gets what is left.

#![allow(clippy::unwrap_used)]

use formationd::field::{agent_command, cap, AgentInput, Dispersion, FieldParams, Shape, Vec3};
use proptest::prelude::*;

fn params(avoid_priority: bool) -> FieldParams {
    FieldParams {
        shape: Shape {
            r_star: 20.0,
            gamma: 1.0,
            lambda: 1.0,
            dr_in: 1.0,
            dr_out: 1.0,
        },
        dr_avoid: 3.0,
        r_spacing: 6.0,
        gain: 2.0,
        v_max: 2.0,
        dispersion: Dispersion::Surface,
        feedforward: false,
        avoid_priority,
        held: None,
    }
}

fn input<'a>(pos: Vec3, others: &'a [(u32, Vec3)]) -> AgentInput<'a> {
    AgentInput {
        id: 1,
        pos,
        centre: Vec3::zeros(),
        centre_velocity: Vec3::zeros(),
        others,
        obstacles: &[],
    }
}

#[test]
fn a_collision_push_survives_a_band_pull_at_full_speed() {
    // Far outside the band the band part alone asks for far more than
    // v_max inwards (south). A neighbour 1 m to the south pushes north.
    let pos = Vec3::new(200.0, 0.0, 0.0);
    let others = [(2, Vec3::new(199.0, 0.0, 0.0))];
    let p = params(true);
    let t = agent_command(&p, &input(pos, &others));
    let vc = cap(p.gain * t.collision, p.v_max);
    // Collision part (2*3 - 1)/3 = 1.667, times gain 2 = 3.33: capped at 2,
    // so it takes the whole budget and the band gets nothing.
    assert!((vc.norm() - 2.0).abs() < 1e-12);
    assert!((t.v - vc).norm() < 1e-12, "{:?} vs {:?}", t.v, vc);
    assert!(
        t.v.x > 0.0,
        "the vehicle still moves away from its neighbour"
    );
    // Without priority the band's pull wins and the pair closes.
    let t = agent_command(&params(false), &input(pos, &others));
    assert!(t.v.x < 0.0, "{:?}", t.v);
}

#[test]
fn a_partial_collision_share_is_whole_and_the_band_gets_the_remainder() {
    // A neighbour 2.95 m to the west: collision part (6 - 2.95)/3 = 1.017
    // east, below v_max = 2 with gain 1; the band pulls south at far more.
    let mut p = params(true);
    p.gain = 1.0;
    let pos = Vec3::new(200.0, 0.0, 0.0);
    let others = [(2, Vec3::new(200.0, -2.95, 0.0))];
    let t = agent_command(&p, &input(pos, &others));
    let vc = cap(p.gain * t.collision, p.v_max);
    assert!(vc.norm() < p.v_max && vc.norm() > 0.9);
    // Kept whole: exactly gain * C.
    assert!((vc - p.gain * t.collision).norm() < 1e-15);
    let rest = t.v - vc;
    // The remainder points where the band (and dispersion) point and fills
    // the rest of the budget exactly.
    let want = p.gain * (t.band + t.dispersion);
    assert!((rest.norm() - (p.v_max - vc.norm())).abs() < 1e-12);
    assert!((rest.normalize() - want.normalize()).norm() < 1e-12);
    assert!(t.v.norm() <= p.v_max + 1e-12);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn the_budget_split_holds_everywhere(
        pos in prop::array::uniform3(-60.0f64..60.0),
        rel in prop::collection::vec(prop::array::uniform3(-4.0f64..4.0), 1..5),
        gain in 0.1f64..5.0,
        v_max in 0.5f64..5.0,
    ) {
        let mut p = params(true);
        p.gain = gain;
        p.v_max = v_max;
        let pos = Vec3::new(pos[0], pos[1], pos[2]);
        let others: Vec<(u32, Vec3)> = rel
            .iter()
            .enumerate()
            .map(|(i, r)| (i as u32 + 2, pos + Vec3::new(r[0], r[1], r[2])))
            .collect();
        let t = agent_command(&p, &input(pos, &others));
        let vc = cap(gain * t.collision, v_max);
        let rest = cap(gain * (t.band + t.dispersion), v_max - vc.norm());
        // The collision share never exceeds the cap...
        prop_assert!(vc.norm() <= v_max + 1e-12);
        // ...the command is exactly share + capped remainder...
        prop_assert!((t.v - (vc + rest)).norm() < 1e-9);
        // ...so the whole is within the cap; a share that fills the cap
        // leaves the band nothing.
        prop_assert!(t.v.norm() <= v_max + 1e-9);
        if (gain * t.collision).norm() >= v_max {
            prop_assert!((t.v - vc).norm() < 1e-9);
        }
    }
}
