//! The peer table's rules, one test each, driven by a fake clock (`now` is a
//! plain `Duration` the test advances).
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::time::Duration;

use formationd::peers::{
    Obstacle, PeerEvent, PeerParams, PeerParamsError, PeerSnapshot, PeerTable, RejectReason,
    ReportOutcome, DEFAULT_OBSTACLE_GROWTH, DEFAULT_PEER_FORGET, DEFAULT_PEER_TIMEOUT,
};
use nalgebra::Vector3;
use proptest::prelude::*;

const DR_AVOID: f64 = 3.0;

fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

fn table() -> PeerTable {
    PeerTable::new(PeerParams::new(DR_AVOID), BTreeSet::new()).unwrap()
}

fn v(n: f64, e: f64, d: f64) -> Vector3<f64> {
    Vector3::new(n, e, d)
}

fn events(t: &mut PeerTable) -> Vec<PeerEvent> {
    std::iter::from_fn(|| t.poll_event()).collect()
}

const OK: ReportOutcome = ReportOutcome::Accepted;

fn rejected(r: RejectReason) -> ReportOutcome {
    ReportOutcome::Rejected(r)
}

#[test]
fn defaults_are_the_specs() {
    let p = PeerParams::new(DR_AVOID);
    assert_eq!(p.peer_timeout, Duration::from_secs(1));
    assert_eq!(p.peer_forget, Duration::from_secs(30));
    assert_eq!(p.obstacle_growth, 0.5);
    assert_eq!(p.obstacle_radius_max, 2.0 * DR_AVOID);
    assert_eq!(
        (
            DEFAULT_PEER_TIMEOUT,
            DEFAULT_PEER_FORGET,
            DEFAULT_OBSTACLE_GROWTH
        ),
        (p.peer_timeout, p.peer_forget, p.obstacle_growth)
    );
}

#[test]
fn invalid_params_are_refused() {
    let mut p = PeerParams::new(DR_AVOID);
    p.peer_forget = p.peer_timeout;
    assert!(matches!(
        PeerTable::new(p, BTreeSet::new()),
        Err(PeerParamsError::ForgetNotAfterTimeout { .. })
    ));
    let mut p = PeerParams::new(DR_AVOID);
    p.obstacle_radius_max = DR_AVOID - 0.1;
    assert!(matches!(
        PeerTable::new(p, BTreeSet::new()),
        Err(PeerParamsError::RadiusMaxBelowAvoid { .. })
    ));
    assert!(matches!(
        PeerTable::new(PeerParams::new(f64::NAN), BTreeSet::new()),
        Err(PeerParamsError::NotPositive {
            name: "dr_avoid",
            ..
        })
    ));
    let mut p = PeerParams::new(DR_AVOID);
    p.obstacle_growth = -1.0;
    assert!(PeerTable::new(p, BTreeSet::new()).is_err());
}

#[test]
fn freshness_is_judged_by_the_receivers_clock_on_arrival() {
    let mut t = table();
    // The sender's clock says 10 minutes; only arrival time matters.
    assert_eq!(
        t.handle_report(ms(5_000), 2, 600_000, v(1.0, 2.0, -3.0)),
        OK
    );
    assert_eq!(t.snapshot(ms(5_000)).active, vec![(2, v(1.0, 2.0, -3.0))]);
    assert_eq!(
        t.snapshot(ms(6_000)).active.len(),
        1,
        "exactly peer_timeout old is still active"
    );
    let s = t.snapshot(ms(6_001));
    assert!(s.active.is_empty());
    assert_eq!(s.obstacles.len(), 1);
    assert_eq!(
        events(&mut t),
        vec![
            PeerEvent::Joined {
                id: 2,
                pos: v(1.0, 2.0, -3.0)
            },
            PeerEvent::WentSilent {
                id: 2,
                pos: v(1.0, 2.0, -3.0),
                silent_for: ms(1_001)
            },
        ]
    );
}

#[test]
fn timeout_then_obstacle_then_forget() {
    let mut t = table();
    t.handle_report(ms(0), 4, 10, v(10.0, 0.0, -5.0));
    t.handle_report(ms(0), 3, 10, v(0.0, 10.0, -5.0));
    t.handle_report(ms(20_000), 3, 20_010, v(0.0, 10.0, -5.0));
    let s = t.snapshot(ms(20_500));
    assert_eq!(s.active, vec![(3, v(0.0, 10.0, -5.0))]);
    assert_eq!(
        s.obstacles
            .iter()
            .map(|o| (o.id, o.pos))
            .collect::<Vec<_>>(),
        vec![(4, v(10.0, 0.0, -5.0))]
    );
    // 29.999 s silent: still an obstacle; 30 s: forgotten and removed.
    // (Peer 3, silent for 10 s by then, is an obstacle too.)
    let ids = |s: &PeerSnapshot| s.obstacles.iter().map(|o| o.id).collect::<Vec<_>>();
    assert_eq!(ids(&t.snapshot(ms(29_999))), vec![3, 4]);
    assert_eq!(ids(&t.snapshot(ms(30_000))), vec![3]);
    assert_eq!(t.len(), 1);
    let ev = events(&mut t);
    assert!(ev.contains(&PeerEvent::WentSilent {
        id: 4,
        pos: v(10.0, 0.0, -5.0),
        silent_for: ms(20_500)
    }));
    assert!(ev.contains(&PeerEvent::Forgotten {
        id: 4,
        silent_for: ms(30_000)
    }));
    // WentSilent is reported once, not at every snapshot.
    assert_eq!(
        ev.iter()
            .filter(|e| matches!(e, PeerEvent::WentSilent { id: 4, .. }))
            .count(),
        1
    );
    // Heard again after being forgotten: joins afresh.
    assert_eq!(t.handle_report(ms(31_000), 4, 5, v(50.0, 0.0, 0.0)), OK);
    assert_eq!(
        events(&mut t).last(),
        Some(&PeerEvent::Joined {
            id: 4,
            pos: v(50.0, 0.0, 0.0)
        })
    );
}

#[test]
fn obstacle_radius_grows_from_last_heard_and_is_capped() {
    let mut t = table();
    t.handle_report(ms(0), 9, 0, v(0.0, 0.0, 0.0));
    let radius = |t: &mut PeerTable, now| t.snapshot(now).obstacles[0].radius;
    // Age is time since last heard: at 1.5 s, 3 + 0.5 * 1.5.
    assert!((radius(&mut t, ms(1_500)) - (DR_AVOID + 0.75)).abs() < 1e-12);
    assert!((radius(&mut t, ms(4_000)) - (DR_AVOID + 2.0)).abs() < 1e-12);
    // Cap 2 dr_avoid = 6 m, reached at 6 s.
    assert!((radius(&mut t, ms(6_000)) - 2.0 * DR_AVOID).abs() < 1e-12);
    assert_eq!(radius(&mut t, ms(25_000)), 2.0 * DR_AVOID);
}

#[test]
fn obstacle_comes_back_to_life() {
    let mut t = table();
    t.handle_report(ms(0), 9, 0, v(0.0, 0.0, 0.0));
    assert_eq!(t.snapshot(ms(3_000)).obstacles.len(), 1);
    assert_eq!(t.handle_report(ms(3_100), 9, 3_100, v(1.0, 0.0, 0.0)), OK);
    let s = t.snapshot(ms(3_100));
    assert_eq!((s.active.len(), s.obstacles.len()), (1, 0));
    assert!(events(&mut t).contains(&PeerEvent::Returned {
        id: 9,
        pos: v(1.0, 0.0, 0.0),
        silent_for: ms(3_100)
    }));
}

#[test]
fn out_of_order_reports_are_dropped() {
    let mut t = table();
    assert_eq!(t.handle_report(ms(1_000), 5, 2_000, v(0.0, 0.0, 0.0)), OK);
    assert_eq!(t.handle_report(ms(1_050), 5, 2_100, v(0.5, 0.0, 0.0)), OK);
    // Sent earlier, arrived later; and a duplicate.
    assert_eq!(
        t.handle_report(ms(1_060), 5, 2_050, v(0.25, 0.0, 0.0)),
        rejected(RejectReason::OutOfOrder)
    );
    assert_eq!(
        t.handle_report(ms(1_070), 5, 2_100, v(0.5, 0.0, 0.0)),
        rejected(RejectReason::OutOfOrder)
    );
    assert_eq!(t.snapshot(ms(1_070)).active, vec![(5, v(0.5, 0.0, 0.0))]);
    assert_eq!(t.stats().out_of_order, 2);
}

#[test]
fn restarted_sender_is_accepted() {
    let mut t = table();
    t.handle_report(ms(0), 5, 500_000, v(0.0, 0.0, 0.0));
    // Clock back by 499.9 s while still talking: a restart, accepted at once.
    assert_eq!(t.handle_report(ms(100), 5, 100, v(0.5, 0.0, 0.0)), OK);
    assert_eq!(t.stats().restarts, 1);
    assert!(events(&mut t).contains(&PeerEvent::Restarted {
        id: 5,
        pos: v(0.5, 0.0, 0.0)
    }));
    // A small step back after a silence longer than peer_timeout: also a
    // restart (a sender that ran only briefly before restarting).
    t.handle_report(ms(200), 5, 1_000, v(0.5, 0.0, 0.0));
    assert_eq!(t.handle_report(ms(1_300), 5, 900, v(0.5, 0.0, 0.0)), OK);
    assert_eq!(t.stats().restarts, 2);
    // But the same small step back without the silence is reordering.
    assert_eq!(
        t.handle_report(ms(1_400), 5, 800, v(0.5, 0.0, 0.0)),
        rejected(RejectReason::OutOfOrder)
    );
}

#[test]
fn position_jumps_faster_than_max_peer_speed_are_refused() {
    let mut t = table();
    let p = t.params().clone();
    t.handle_report(ms(0), 6, 1_000, v(0.0, 0.0, 0.0));
    // 100 ms of sender time at 30 m/s plus 1 m of noise: 4 m allowed.
    let allowed = p.max_peer_speed * 0.1 + p.jump_tolerance;
    assert_eq!(
        t.handle_report(ms(100), 6, 1_100, v(allowed + 0.01, 0.0, 0.0)),
        rejected(RejectReason::TooFast)
    );
    assert_eq!(
        t.handle_report(ms(100), 6, 1_100, v(allowed - 0.01, 0.0, 0.0)),
        OK
    );
    assert_eq!(t.stats().too_fast, 1);
}

#[test]
fn jump_check_survives_zero_dt_and_a_sender_clock_running_ahead() {
    let mut t = table();
    t.handle_report(ms(0), 6, 1_000, v(0.0, 0.0, 0.0));
    // Two reports arriving at the same instant, 1 ms of sender time apart:
    // no division by zero, only the tolerance plus 3 cm allowed.
    assert_eq!(t.handle_report(ms(0), 6, 1_001, v(0.5, 0.0, 0.0)), OK);
    assert_eq!(
        t.handle_report(ms(0), 6, 1_002, v(5.0, 0.0, 0.0)),
        rejected(RejectReason::TooFast)
    );
    // A sender claiming an hour passed, 100 ms after its last report: the
    // interval is capped by the receiver's clock (100 ms + 250 ms slack),
    // so a 1 km teleport is refused.
    assert_eq!(
        t.handle_report(ms(100), 6, 3_601_001, v(1000.0, 0.0, 0.0)),
        rejected(RejectReason::TooFast)
    );
    // A restart is measured over the receiver's time since last heard.
    assert_eq!(t.handle_report(ms(2_000), 6, 10, v(60.0, 0.0, 0.0)), OK);
}

#[test]
fn a_refused_jump_does_not_lock_a_peer_out_forever() {
    let mut t = table();
    // A bogus first report far from where the peer really is.
    t.handle_report(ms(0), 6, 1_000, v(500.0, 0.0, 0.0));
    let mut accepted_at = None;
    for i in 1..=400u64 {
        let now = ms(i * 50);
        if t.handle_report(now, 6, 1_000 + (i * 50) as u32, v(0.0, 0.0, 0.0)) == OK {
            accepted_at = Some(now);
            break;
        }
    }
    // Meanwhile it was an obstacle at the bogus position; after about
    // 500 m / 30 m/s it is believed again.
    let at = accepted_at.expect("never accepted");
    assert!(at > ms(15_000) && at < ms(18_000), "{at:?}");
}

#[test]
fn roster_is_enforced() {
    let mut p = PeerParams::new(DR_AVOID);
    p.roster = Some(BTreeSet::from([1, 2, 3]));
    let mut t = PeerTable::new(p, BTreeSet::new()).unwrap();
    assert_eq!(
        t.handle_report(ms(0), 4, 0, v(0.0, 0.0, 0.0)),
        rejected(RejectReason::OffRoster)
    );
    assert_eq!(
        t.handle_report(ms(0), 0, 0, v(0.0, 0.0, 0.0)),
        rejected(RejectReason::OffRoster)
    );
    assert_eq!(t.handle_report(ms(0), 3, 0, v(0.0, 0.0, 0.0)), OK);
    assert_eq!(
        t.snapshot(ms(0))
            .active
            .iter()
            .map(|a| a.0)
            .collect::<Vec<_>>(),
        vec![3]
    );
    assert_eq!(t.stats().off_roster, 2);
}

#[test]
fn own_vehicles_are_ignored() {
    let mut t = PeerTable::new(PeerParams::new(DR_AVOID), BTreeSet::from([1, 2])).unwrap();
    assert_eq!(
        t.handle_report(ms(0), 1, 0, v(0.0, 0.0, 0.0)),
        rejected(RejectReason::OwnVehicle)
    );
    assert_eq!(t.handle_report(ms(0), 3, 0, v(0.0, 0.0, 0.0)), OK);
    assert_eq!(t.stats().own_vehicle, 1);
    // A vehicle that becomes our own is removed from the table.
    t.set_own_vehicles(BTreeSet::from([1, 2, 3]));
    assert_eq!(t.snapshot(ms(0)), PeerSnapshot::default());
}

#[test]
fn non_finite_positions_never_enter_the_table() {
    let mut t = table();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert_eq!(
            t.handle_report(ms(0), 7, 0, v(0.0, bad, 0.0)),
            rejected(RejectReason::NonFinite)
        );
    }
    assert!(t.is_empty());
    t.handle_report(ms(0), 7, 0, v(0.0, 0.0, 0.0));
    assert_eq!(
        t.handle_report(ms(10), 7, 10, v(f64::NAN, 0.0, 0.0)),
        rejected(RejectReason::NonFinite)
    );
    assert_eq!(t.snapshot(ms(10)).active, vec![(7, v(0.0, 0.0, 0.0))]);
    assert_eq!(t.stats().non_finite, 4);
}

#[test]
fn snapshot_is_sorted_by_ascending_id() {
    let mut t = table();
    for id in [200u8, 3, 77, 1, 150] {
        t.handle_report(ms(0), id, 0, v(f64::from(id), 0.0, 0.0));
    }
    for id in [90u8, 10, 250] {
        t.handle_report(ms(2_000), id, 0, v(f64::from(id), 0.0, 0.0));
    }
    let s = t.snapshot(ms(2_500));
    assert_eq!(
        s.active.iter().map(|a| a.0).collect::<Vec<_>>(),
        vec![10, 90, 250]
    );
    assert_eq!(
        s.obstacles
            .iter()
            .map(|o: &Obstacle| o.id)
            .collect::<Vec<_>>(),
        vec![1, 3, 77, 150, 200]
    );
}

proptest! {
    /// Whatever arrives, in whatever order: the snapshot holds only finite
    /// positions, active within the timeout, obstacles with a radius in
    /// [dr_avoid, obstacle_radius_max], sorted and without duplicates.
    #[test]
    fn snapshot_invariants(reports in proptest::collection::vec(
        (0u64..40_000, 0u8..6, any::<u32>(), prop_oneof![Just(f64::NAN), -100.0f64..100.0]), 0..80)
    ) {
        let mut t = table();
        let mut reports = reports;
        reports.sort_by_key(|r| r.0);
        let mut now = ms(0);
        for (at, id, tbm, x) in reports {
            now = ms(at);
            t.handle_report(now, id, tbm, v(x, 0.0, 0.0));
            let s = t.snapshot(now);
            let ids: Vec<u8> = s.active.iter().map(|a| a.0).chain(s.obstacles.iter().map(|o| o.id)).collect();
            let set: BTreeSet<u8> = ids.iter().copied().collect();
            prop_assert_eq!(set.len(), ids.len());
            prop_assert!(s.active.windows(2).all(|w| w[0].0 < w[1].0));
            prop_assert!(s.obstacles.windows(2).all(|w| w[0].id < w[1].id));
            prop_assert!(s.active.iter().all(|a| a.1.iter().all(|c| c.is_finite())));
            for o in &s.obstacles {
                prop_assert!(o.pos.iter().all(|c| c.is_finite()));
                prop_assert!(o.radius >= DR_AVOID && o.radius <= 2.0 * DR_AVOID);
            }
        }
        // Long after everything, nothing is left.
        let s = t.snapshot(now + DEFAULT_PEER_FORGET);
        prop_assert!(s.active.is_empty() && s.obstacles.is_empty());
    }
}
