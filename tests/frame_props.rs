//! Properties of `frame`: projections are finite and round-trip to the
//! millimetre anywhere on the globe within 20 km of the origin, and two
//! vehicles with different estimator origins agree on where a point is in
//! the fleet frame to 2 cm (origins within 50 m, points within 500 m,
//! latitudes up to 60 degrees; see `frame`'s docs for the error of the
//! constant-offset model, which grows with latitude and distance).
#![allow(clippy::unwrap_used)]

use formationd::frame::{FrameSource, GeoPoint, OriginUpdate, Projection, VehicleFrame};
use nalgebra::Vector3;
use proptest::prelude::*;

fn projection() -> impl Strategy<Value = Projection> {
    prop_oneof![Just(Projection::Px4), Just(Projection::ArduPilot)]
}

/// Origins away from the poles (both autopilots' local frames degrade
/// there; ArduPilot's clamps its longitude scale), anywhere in longitude.
fn origin() -> impl Strategy<Value = GeoPoint> {
    (-80.0f64..80.0, -180.0f64..180.0, -100.0f64..4000.0)
        .prop_map(|(lat, lon, alt)| GeoPoint::new(lat, lon, alt).unwrap())
}

fn ned(max: f64) -> impl Strategy<Value = Vector3<f64>> {
    (-max..max, -max..max, -500.0f64..500.0).prop_map(|(n, e, d)| Vector3::new(n, e, d))
}

proptest! {
    #[test]
    fn unproject_then_project_is_identity_to_a_millimetre(
        proj in projection(), o in origin(), v in ned(20_000.0)
    ) {
        let p = proj.unproject(&o, &v);
        prop_assert!(p.validate().is_ok(), "{p:?}");
        let back = proj.project(&o, &p);
        prop_assert!(back.iter().all(|x| x.is_finite()));
        prop_assert!((back - v).norm() < 1e-3, "{v} -> {p:?} -> {back}");
    }

    #[test]
    fn project_is_finite_for_any_valid_pair(
        proj in projection(),
        a in (-90.0f64..=90.0, -180.0f64..=180.0),
        b in (-90.0f64..=90.0, -180.0f64..=180.0),
    ) {
        let a = GeoPoint::new(a.0, a.1, 0.0).unwrap();
        let b = GeoPoint::new(b.0, b.1, 0.0).unwrap();
        let v = proj.project(&a, &b);
        prop_assert!(v.iter().all(|x| x.is_finite()), "{a:?} {b:?} {v}");
    }

    #[test]
    fn two_vehicles_agree_in_the_fleet_frame_to_centimetres(
        proj in projection(),
        fleet in (-60.0f64..60.0, -180.0f64..180.0, 0.0f64..3000.0)
            .prop_map(|(lat, lon, alt)| GeoPoint::new(lat, lon, alt).unwrap()),
        o1 in ned(50.0),
        o2 in ned(50.0),
        target in ned(500.0),
    ) {
        // Two vehicles whose estimator origins lie within 50 m of the fleet
        // origin both observe the same geographic point (within 500 m):
        // each in its own local frame, as its autopilot would compute it.
        let origin1 = proj.unproject(&fleet, &o1);
        let origin2 = proj.unproject(&fleet, &o2);
        let point = proj.unproject(&fleet, &target);
        let mut f1 = VehicleFrame::new(FrameSource::GpsOrigin, proj, fleet).unwrap();
        let mut f2 = VehicleFrame::new(FrameSource::GpsOrigin, proj, fleet).unwrap();
        // The origin goes over MAVLink as integers, as GPS_GLOBAL_ORIGIN does.
        let enc = |g: &GeoPoint| ((g.lat_deg * 1e7).round() as i32, (g.lon_deg * 1e7).round() as i32, (g.alt_m * 1e3).round() as i32);
        let (a, b, c) = enc(&origin1);
        let up = f1.handle_gps_origin(a, b, c);
        prop_assert!(matches!(up, OriginUpdate::Initial { .. }), "{:?}", up);
        let (a, b, c) = enc(&origin2);
        let up = f2.handle_gps_origin(a, b, c);
        prop_assert!(matches!(up, OriginUpdate::Initial { .. }), "{:?}", up);
        let local1 = proj.project(&f1.origin().unwrap(), &point);
        let local2 = proj.project(&f2.origin().unwrap(), &point);
        let fleet1 = f1.to_fleet(&local1).unwrap();
        let fleet2 = f2.to_fleet(&local2).unwrap();
        prop_assert!((fleet1 - fleet2).norm() < 0.02, "{fleet1} vs {fleet2}");
        // And both agree with the point's own fleet-frame position.
        let truth = proj.project(&fleet, &point);
        prop_assert!((fleet1 - truth).norm() < 0.02, "{fleet1} vs {truth}");
    }
}
