//! The auto engage sequence and mode ownership (SPEC 3.2) in virtual time.
#![allow(clippy::unwrap_used)]

mod harness;

use std::time::Duration;

use formationd::vehicle::{Engage, Phase};
use formationd_sitl::Personality;
use harness::Harness;

#[test]
fn ardupilot_auto_sequence_takes_off_and_flies_the_field() {
    let mut h = Harness::new(1, Personality::ArduPilot, Engage::Auto);
    h.daemon.start_auto(Duration::ZERO);
    let ok = h.run_until(Duration::from_secs(30), |h| {
        h.daemon.vehicles()[0].phase() == &Phase::Field
    });
    let v = &h.daemon.vehicles()[0];
    eprintln!(
        "link {:?} pos {:?} status {:?}",
        v.link(),
        v.last_fleet_position(),
        v.status(h.now)
    );
    assert!(
        ok,
        "phase {:?}, sim mode {:?} armed {} pos {:?}",
        h.daemon.vehicles()[0].phase(),
        h.sims[0].mode(),
        h.sims[0].armed(),
        h.sims[0].local_position()
    );
}
