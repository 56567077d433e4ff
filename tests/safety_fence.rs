//! The fence and the velocity filter of SPEC 7: each rule, and the property
//! that matters when flying: a vehicle that follows the filtered setpoints
//! (with the filter's own acceleration limit) never leaves the fence, however
//! hard the field pushes it out; the filter never adds motion towards a
//! boundary except the way back in.

#![allow(clippy::unwrap_used)]

use formationd::field::Vec3;
use formationd::safety::{
    filter, limit_slew, make_safe, Fence, FenceShape, FenceState, Limits, Margins, SafetyFilter,
};
use proptest::prelude::*;

const A: f64 = 2.0;

fn limits() -> Limits {
    Limits {
        v_max_h: 5.0,
        v_max_up: 3.0,
        v_max_down: 2.0,
        a_max: A,
        min_alt: None,
        dt_max: 0.5,
    }
}

fn margins() -> Margins {
    Margins {
        soft: 1.0,
        hard: 5.0,
        return_speed: 0.8,
    }
}

/// A 100 m square, north 0..100, east 0..100, alt 2..50.
fn square() -> Fence {
    Fence::new(
        FenceShape::Polygon(vec![(0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]),
        2.0,
        50.0,
        margins(),
    )
    .unwrap()
}

/// An L (concave): the square without its north-east quarter.
fn ell() -> Fence {
    Fence::new(
        FenceShape::Polygon(vec![
            (0.0, 0.0),
            (100.0, 0.0),
            (100.0, 50.0),
            (50.0, 50.0),
            (50.0, 100.0),
            (0.0, 100.0),
        ]),
        2.0,
        50.0,
        margins(),
    )
    .unwrap()
}

fn cylinder() -> Fence {
    Fence::new(
        FenceShape::Cylinder {
            n: 50.0,
            e: 50.0,
            radius: 40.0,
        },
        2.0,
        50.0,
        margins(),
    )
    .unwrap()
}

/// A position `alt` metres up (NED down = -alt).
fn at(n: f64, e: f64, alt: f64) -> Vec3 {
    Vec3::new(n, e, -alt)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn far_from_every_boundary_the_command_passes_unchanged() {
    let f = square();
    let v = Vec3::new(3.0, -2.0, 0.5);
    let out = make_safe(Some(&f), &limits(), at(50.0, 50.0, 20.0), Vec3::zeros(), v);
    assert_eq!(out.v, v);
    assert_eq!(out.fence, FenceState::Inside { margin: 18.0 });
    assert!(!out.applied.fence && !out.applied.speed_cap);
}

#[test]
fn closing_speed_on_a_wall_is_cut_to_the_braking_envelope() {
    let f = square();
    // 2 m from the north wall: at most sqrt(2 * 2 * 2) = 2.83 m/s north.
    let pos = at(98.0, 50.0, 20.0);
    let out = make_safe(
        Some(&f),
        &limits(),
        pos,
        Vec3::zeros(),
        Vec3::new(4.0, 1.0, 0.0),
    );
    assert!(close(out.v.x, (2.0 * A * 2.0).sqrt()), "{:?}", out.v);
    // The tangential part is kept.
    assert!(close(out.v.y, 1.0));
    assert!(out.applied.fence);
    // Motion away from the wall is never touched.
    let out = make_safe(
        Some(&f),
        &limits(),
        pos,
        Vec3::zeros(),
        Vec3::new(-4.0, 1.0, 0.0),
    );
    assert_eq!(out.v, Vec3::new(-4.0, 1.0, 0.0));
    // On the wall: nothing further out at all.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(100.0, 50.0, 20.0),
        Vec3::zeros(),
        Vec3::new(4.0, 1.0, 0.0),
    );
    assert!(close(out.v.x, 0.0) && close(out.v.y, 1.0), "{:?}", out.v);
}

#[test]
fn a_vehicle_already_too_fast_for_its_braking_distance_gets_no_outward_command() {
    let f = square();
    // 1 m from the wall, flying at it at 3 m/s: its braking distance is
    // 2.25 m, so even the envelope's sqrt(4) = 2 m/s is too much.
    let pos = at(99.0, 50.0, 20.0);
    let out = make_safe(
        Some(&f),
        &limits(),
        pos,
        Vec3::new(3.0, 0.0, 0.0),
        Vec3::new(4.0, 0.0, 0.0),
    );
    assert!(out.applied.overspeed);
    assert!(close(out.v.x, 0.0), "{:?}", out.v);
    // The same command while hovering gets the envelope.
    let out = make_safe(
        Some(&f),
        &limits(),
        pos,
        Vec3::zeros(),
        Vec3::new(4.0, 0.0, 0.0),
    );
    assert!(close(out.v.x, 2.0));
}

#[test]
fn a_convex_corner_bounds_both_walls_and_adds_nothing() {
    let f = square();
    // 1 m from the north wall and 2 m from the east wall.
    let pos = at(99.0, 98.0, 20.0);
    let cmd = Vec3::new(3.0, 3.0, 0.0);
    let out = make_safe(Some(&f), &limits(), pos, Vec3::zeros(), cmd);
    assert!(out.v.x <= (2.0 * A * 1.0).sqrt() + 1e-9, "{:?}", out.v);
    assert!(out.v.y <= (2.0 * A * 2.0).sqrt() + 1e-9, "{:?}", out.v);
    assert!(out.v.x >= 0.0 && out.v.y >= 0.0);
    // Along one wall, into the corner: the other wall still bounds it.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(100.0, 99.5, 20.0),
        Vec3::zeros(),
        Vec3::new(0.0, 4.0, 0.0),
    );
    assert!(
        out.v.y <= (2.0 * A * 0.5).sqrt() + 1e-9 && close(out.v.x, 0.0),
        "{:?}",
        out.v
    );
}

#[test]
fn a_concave_corner_bounds_the_radial_approach() {
    let f = ell();
    // Inside the L, south-west of its inner (reflex) corner at (50, 50).
    let pos = at(48.0, 48.0, 20.0);
    let out = make_safe(
        Some(&f),
        &limits(),
        pos,
        Vec3::zeros(),
        Vec3::new(3.0, 3.0, 0.0),
    );
    let d = 8.0f64.sqrt();
    let radial = (out.v.x + out.v.y) / 2.0f64.sqrt();
    assert!(radial <= (2.0 * A * d).sqrt() + 1e-9, "{:?}", out.v);
    assert!(out.applied.fence);
}

#[test]
fn outside_within_the_soft_margin_only_stops_outward_motion() {
    let f = square();
    let pos = at(100.5, 50.0, 20.0);
    let out = make_safe(
        Some(&f),
        &limits(),
        pos,
        Vec3::zeros(),
        Vec3::new(2.0, 1.0, 0.0),
    );
    assert_eq!(out.fence, FenceState::Outside { by: 0.5 });
    assert!(close(out.v.x, 0.0) && close(out.v.y, 1.0));
    // No command: nothing is added.
    let out = make_safe(Some(&f), &limits(), pos, Vec3::zeros(), Vec3::zeros());
    assert_eq!(out.v, Vec3::zeros());
    assert!(!out.applied.returning);
}

#[test]
fn beyond_the_soft_margin_the_vehicle_is_sent_back_in() {
    let f = square();
    let pos = at(102.0, 50.0, 20.0);
    let out = make_safe(Some(&f), &limits(), pos, Vec3::zeros(), Vec3::zeros());
    assert_eq!(out.fence, FenceState::Returning { by: 2.0 });
    assert!(close(out.v.x, -0.8) && close(out.v.y, 0.0), "{:?}", out.v);
    assert!(out.applied.returning && !out.breach());
    // A faster inward command is kept.
    let out = make_safe(
        Some(&f),
        &limits(),
        pos,
        Vec3::zeros(),
        Vec3::new(-3.0, 0.0, 0.0),
    );
    assert!(close(out.v.x, -3.0));
    // Beyond the hard margin it is a breach, still pointing back in.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(106.0, 50.0, 20.0),
        Vec3::zeros(),
        Vec3::zeros(),
    );
    assert!(out.breach());
    assert!(out.v.x < 0.0);
    // Past a corner the way back is along the diagonal.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(103.0, 104.0, 20.0),
        Vec3::zeros(),
        Vec3::zeros(),
    );
    assert!(
        (out.v - Vec3::new(-0.48, -0.64, 0.0)).norm() < 1e-9,
        "{:?}",
        out.v
    );
}

#[test]
fn floor_and_ceiling_work_the_same_way_vertically() {
    let f = square();
    // 1 m above the floor (alt 3), descending at 2 m/s (+down): cut to 2.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 3.0),
        Vec3::zeros(),
        Vec3::new(0.0, 0.0, 2.0),
    );
    assert!(close(out.v.z, 2.0));
    let out = make_safe(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 2.25),
        Vec3::zeros(),
        Vec3::new(0.0, 0.0, 2.0),
    );
    assert!(close(out.v.z, (2.0 * A * 0.25).sqrt()), "{:?}", out.v);
    // 0.5 m below the ceiling climbing at 3 m/s (-down): cut to sqrt(2).
    let out = make_safe(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 49.5),
        Vec3::zeros(),
        Vec3::new(0.0, 0.0, -3.0),
    );
    assert!(close(out.v.z, -(2.0f64).sqrt()), "{:?}", out.v);
    // 3 m above the ceiling: descends at the return speed.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 53.0),
        Vec3::zeros(),
        Vec3::new(0.0, 0.0, -1.0),
    );
    assert!(close(out.v.z, 0.8) && out.applied.returning);
    // 2 m below the floor: climbs.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 0.0),
        Vec3::zeros(),
        Vec3::zeros(),
    );
    assert!(close(out.v.z, -0.8));
    // Descending through the floor too fast to stop: no descent at all.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 2.5),
        Vec3::new(0.0, 0.0, 2.0),
        Vec3::new(0.0, 0.0, 2.0),
    );
    assert!(close(out.v.z, 0.0) && out.applied.overspeed);
}

#[test]
fn cylinder_wall_and_centre() {
    let f = cylinder();
    // 2 m inside the wall on the east side.
    let out = make_safe(
        Some(&f),
        &limits(),
        at(50.0, 88.0, 20.0),
        Vec3::zeros(),
        Vec3::new(0.0, 5.0, 0.0),
    );
    assert!(close(out.v.y, (2.0 * A * 2.0).sqrt()));
    // A 1 m cylinder: at its exact centre every direction is 1 m from the wall.
    let tiny = Fence::new(
        FenceShape::Cylinder {
            n: 0.0,
            e: 0.0,
            radius: 1.0,
        },
        f64::NEG_INFINITY,
        f64::INFINITY,
        margins(),
    )
    .unwrap();
    let out = make_safe(
        Some(&tiny),
        &limits(),
        Vec3::zeros(),
        Vec3::zeros(),
        Vec3::new(3.0, 4.0, 0.0),
    );
    assert!(close(out.v.norm(), (2.0 * A).sqrt()), "{:?}", out.v);
}

#[test]
fn speed_caps_and_minimum_altitude() {
    let mut l = limits();
    let out = make_safe(
        None,
        &l,
        at(0.0, 0.0, 10.0),
        Vec3::zeros(),
        Vec3::new(6.0, 8.0, 5.0),
    );
    assert!(close(out.v.x, 3.0) && close(out.v.y, 4.0) && close(out.v.z, 2.0));
    assert!(out.applied.speed_cap);
    assert_eq!(out.fence, FenceState::NoFence);
    let out = make_safe(
        None,
        &l,
        at(0.0, 0.0, 10.0),
        Vec3::zeros(),
        Vec3::new(0.0, 0.0, -9.0),
    );
    assert!(close(out.v.z, -3.0));
    l.min_alt = Some(3.0);
    // Below 3 m: no descent, climbing allowed.
    let out = make_safe(
        None,
        &l,
        at(0.0, 0.0, 2.0),
        Vec3::zeros(),
        Vec3::new(1.0, 0.0, 1.0),
    );
    assert_eq!(out.v, Vec3::new(1.0, 0.0, 0.0));
    assert!(out.applied.min_alt);
    let out = make_safe(
        None,
        &l,
        at(0.0, 0.0, 2.0),
        Vec3::zeros(),
        Vec3::new(0.0, 0.0, -1.0),
    );
    assert_eq!(out.v, Vec3::new(0.0, 0.0, -1.0));
    let out = make_safe(
        None,
        &l,
        at(0.0, 0.0, 4.0),
        Vec3::zeros(),
        Vec3::new(0.0, 0.0, 1.0),
    );
    assert_eq!(out.v, Vec3::new(0.0, 0.0, 1.0));
}

#[test]
fn non_finite_inputs_give_zero() {
    let f = square();
    let ok = at(50.0, 50.0, 20.0);
    let nan = f64::NAN;
    let inf = f64::INFINITY;
    let cases = [
        (
            Vec3::new(nan, 50.0, -20.0),
            Vec3::zeros(),
            Vec3::new(1.0, 0.0, 0.0),
        ),
        (ok, Vec3::new(0.0, inf, 0.0), Vec3::new(1.0, 0.0, 0.0)),
        (ok, Vec3::zeros(), Vec3::new(1.0, nan, 0.0)),
        (ok, Vec3::zeros(), Vec3::new(-inf, 0.0, 0.0)),
    ];
    for (pos, vel, cmd) in cases {
        for fence in [Some(&f), None] {
            let out = make_safe(fence, &limits(), pos, vel, cmd);
            assert_eq!(out.v, Vec3::zeros());
            assert!(out.applied.invalid_input);
            let out = filter(
                fence,
                &limits(),
                pos,
                vel,
                cmd,
                Some(Vec3::new(1.0, 1.0, 0.0)),
                0.05,
            );
            assert_eq!(out.v, Vec3::zeros());
        }
    }
    // Unusable limits too.
    let mut bad = limits();
    bad.a_max = nan;
    let out = make_safe(Some(&f), &bad, ok, Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0));
    assert_eq!(out.v, Vec3::zeros());
    assert!(!bad.validate().is_empty() && limits().validate().is_empty());
}

#[test]
fn slew_limit_and_its_dt_guards() {
    let prev = Vec3::new(1.0, 0.0, 0.0);
    let want = Vec3::new(1.0, 4.0, 0.0);
    let out = limit_slew(want, prev, 2.0, 0.05, 0.5);
    assert!(close((out - prev).norm(), 0.1));
    assert!((out - prev).normalize().dot(&Vec3::new(0.0, 1.0, 0.0)) > 1.0 - 1e-12);
    // Zero, negative, NaN dt: no change.
    for dt in [0.0, -1.0, f64::NAN] {
        assert_eq!(limit_slew(want, prev, 2.0, dt, 0.5), prev);
    }
    // A huge gap counts as dt_max.
    let out = limit_slew(want, prev, 2.0, 1e9, 0.5);
    assert!(close((out - prev).norm(), 1.0));
    let out = limit_slew(want, prev, 2.0, f64::INFINITY, 0.5);
    assert!(close((out - prev).norm(), 1.0));
    // Small steps pass.
    assert_eq!(
        limit_slew(Vec3::new(1.05, 0.0, 0.0), prev, 2.0, 0.05, 0.5),
        Vec3::new(1.05, 0.0, 0.0)
    );
    // Garbage previous counts as zero; garbage command keeps the previous.
    assert!(close(
        limit_slew(want, Vec3::new(f64::NAN, 0.0, 0.0), 2.0, 0.05, 0.5).norm(),
        0.1
    ));
    assert_eq!(
        limit_slew(Vec3::new(f64::NAN, 0.0, 0.0), prev, 2.0, 0.05, 0.5),
        prev
    );
}

#[test]
fn the_fence_wins_over_the_slew_limit() {
    let f = square();
    // At the north wall, the previous setpoint 3 m/s north: the slew limit
    // alone would allow 2.9; the fence allows nothing outward.
    let out = filter(
        Some(&f),
        &limits(),
        at(100.0, 50.0, 20.0),
        Vec3::zeros(),
        Vec3::new(3.0, 0.0, 0.0),
        Some(Vec3::new(3.0, 0.0, 0.0)),
        0.05,
    );
    assert!(close(out.v.x, 0.0), "{:?}", out.v);
    // Far inside, the slew limit holds.
    let out = filter(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 20.0),
        Vec3::zeros(),
        Vec3::new(3.0, 0.0, 0.0),
        Some(Vec3::zeros()),
        0.05,
    );
    assert!(close(out.v.x, 0.1) && out.applied.slew);
    // The first setpoint slews from the vehicle's own velocity.
    let out = filter(
        Some(&f),
        &limits(),
        at(50.0, 50.0, 20.0),
        Vec3::new(2.0, 0.0, 0.0),
        Vec3::new(3.0, 0.0, 0.0),
        None,
        0.05,
    );
    assert!(close(out.v.x, 2.1));
}

#[test]
fn a_head_on_approach_to_a_cylinder_wall_stops_at_it() {
    for dt in [0.02, 0.05, 0.1] {
        let worst = fly(
            &cylinder(),
            at(50.0, 50.0, 20.0),
            Vec3::new(0.0, 10.0, 0.0),
            dt,
        );
        assert!(worst > -A * dt * dt, "dt {dt}: left by {}", -worst);
        assert!(worst < 0.05, "dt {dt}: stopped {worst} m short");
    }
}

fn fence_by(k: u8) -> Fence {
    match k % 3 {
        0 => square(),
        1 => ell(),
        _ => cylinder(),
    }
}

/// Fly a particle that follows the filtered setpoints exactly, with the
/// field pushing it at full speed in one direction for 40 s.
fn fly(fence: &Fence, start: Vec3, push: Vec3, dt: f64) -> f64 {
    let mut sf = SafetyFilter::new(Some(fence.clone()), limits());
    let mut p = start;
    let mut v = Vec3::zeros();
    let mut worst = f64::INFINITY;
    for _ in 0..(40.0 / dt) as usize {
        let out = sf.apply(dt, p, v, push);
        assert!(out.v.iter().all(|x| x.is_finite()));
        v = out.v;
        p += v * dt;
        worst = worst.min(fence.signed_distance(&p));
    }
    worst
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn a_vehicle_following_the_filter_never_leaves_a_polygon_fence(
        k in 0u8..2,
        n in 10.0f64..40.0, e in 10.0f64..40.0, alt in 5.0f64..45.0,
        dir in prop::array::uniform3(-1.0f64..1.0),
        dt in prop::sample::select(vec![0.02, 0.05, 0.1]),
    ) {
        let fence = fence_by(k);
        let push = Vec3::new(dir[0], dir[1], dir[2]);
        prop_assume!(push.norm() > 0.1);
        let push = push.normalize() * 10.0;
        let start = at(n, e, alt);
        prop_assume!(fence.signed_distance(&start) > 0.0);
        let worst = fly(&fence, start, push, dt);
        // The discrete approach overshoots by at most a dt^2 / 2 (without
        // the braking envelope it would be about v dt, 15 to 50 times more).
        prop_assert!(worst > -4.0 * A * dt * dt, "left by {}", -worst);
    }

    #[test]
    fn a_vehicle_sliding_along_a_cylinder_stays_within_the_soft_margin(
        n in 30.0f64..70.0, e in 30.0f64..70.0, alt in 5.0f64..45.0,
        dir in prop::array::uniform3(-1.0f64..1.0),
        dt in prop::sample::select(vec![0.02, 0.05, 0.1]),
    ) {
        // Sliding along a curved wall drifts outwards at second order in
        // the tick; within the soft margin nothing is added (SPEC 7), and
        // beyond it the way back starts.
        let fence = cylinder();
        let push = Vec3::new(dir[0], dir[1], dir[2]);
        prop_assume!(push.norm() > 0.1);
        let worst = fly(&fence, at(n, e, alt), push.normalize() * 10.0, dt);
        prop_assert!(worst > -(fence.margins().soft + 4.0 * A * dt * dt), "left by {}", -worst);
    }

    #[test]
    fn the_filter_only_removes_motion_towards_the_nearest_boundary(
        k in 0u8..3,
        n in -10.0f64..110.0, e in -10.0f64..110.0, alt in -5.0f64..60.0,
        c in prop::array::uniform3(-8.0f64..8.0),
        w in prop::array::uniform3(-6.0f64..6.0),
    ) {
        let fence = fence_by(k);
        let pos = at(n, e, alt);
        let cmd = Vec3::new(c[0], c[1], c[2]);
        let vel = Vec3::new(w[0], w[1], w[2]);
        let l = limits();
        let out = make_safe(Some(&fence), &l, pos, vel, cmd);
        prop_assert!(out.v.iter().all(|x| x.is_finite()));
        prop_assert!(out.v.xy().norm() <= l.v_max_h + 1e-9);
        prop_assert!(out.v.z <= l.v_max_down + 1e-9 && out.v.z >= -l.v_max_up - 1e-9);
        let b = fence.nearest(&pos).unwrap();
        let closing = out.v.dot(&b.normal);
        let capped = formationd::safety::cap_speed(&l, cmd);
        if b.distance > 0.0 {
            prop_assert!(closing <= (2.0 * A * b.distance).sqrt() + 1e-6);
            prop_assert!(closing <= capped.dot(&b.normal).max(0.0) + 1e-6);
        } else if -b.distance <= fence.margins().soft {
            prop_assert!(closing <= 1e-9);
        } else {
            prop_assert!(closing <= -fence.margins().return_speed + 1e-9);
        }
    }
}
