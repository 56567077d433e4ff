//! Both projections of `frame` against independently computed coordinate
//! pairs, and round trips to the millimetre.
//!
//! The reference values were computed outside this crate, in 50-digit
//! arithmetic (Python mpmath), from the projections' definitions, not from
//! the code under test:
//! - PX4: the azimuthal equidistant projection keeps the great-circle
//!   distance `d` and the initial azimuth `az` from the reference, so
//!   `north = d cos(az)`, `east = d sin(az)`, with `d` from the haversine
//!   formula on a sphere of radius 6,371,000 m (PX4 itself uses acos and the
//!   Wolfram MathWorld form: a different formula for the same map).
//! - ArduPilot: `north = dlat_e7 * 0.011131884502145034`,
//!   `east = dlon_e7 * 0.011131884502145034 * cos(mean latitude)`, with the
//!   longitude difference wrapped into [-180, 180) degrees.
//!
//! Pairs: 7 origins (northern and southern hemisphere, the equator, 69.6 N,
//! both sides of the 180-degree meridian with points across it), displaced
//! by about 1 m, 1.3 m, 10 m, 100 m, 700 m, 1 km, 1.5 km and 10-30 km.
#![allow(clippy::unwrap_used)]

use formationd::frame::{GeoPoint, Projection};
use nalgebra::Vector3;

/// (origin lat e7, origin lon e7, point lat e7, point lon e7,
///  PX4 north m, PX4 east m, ArduPilot north m, ArduPilot east m)
#[rustfmt::skip]
const PAIRS: &[(i32, i32, i32, i32, f64, f64, f64, f64)] = &[
    (473977420, 85455940, 473977510, 85455940, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // zurich
    (473977420, 85455940, 473977420, 85456070, 8.1708289235179599e-8, 0.9784891924416523, 0.0, 0.97957964500268903), // zurich
    (473977420, 85455940, 473976783, 85456751, -7.0831136472995537, 6.1042745725996786, -7.0910104278663867, 6.1110736331980956), // zurich
    (473977420, 85455940, 473986413, 85451440, 99.997695435154489, -33.87020164093475, 100.10903732779029, -33.908236802774326), // zurich
    (473977420, 85455940, 473932420, 85385940, -500.35347787862565, -526.92379203744168, -500.93480259652653, -527.48848631084106), // zurich
    (473977420, 85455940, 474067352, 85455940, 999.99821429984564, 0.0, 1001.1126370469072, 0.0), // zurich
    (473977420, 85455940, 474037420, 85575940, 667.23917543794682, 903.1179337990845, 667.91307012870204, 904.17587989542215), // zurich
    (473977420, 85455940, 473977420, 82855940, 32.683311005368823, -19569.747459398999, 0.0, -19591.592900053781), // zurich
    (-338688000, 1512093000, -338687910, 1512093000, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // sydney
    (-338688000, 1512093000, -338688000, 1512093130, -7.58832666950036e-8, 1.2002498709883864, 0.0, 1.2015874591353081), // sydney
    (-338688000, 1512093000, -338688637, 1512093811, -7.0831197805133246, 7.4877070693457918, -7.0910104278663867, 7.4960543521214244), // sydney
    (-338688000, 1512093000, -338679007, 1512088500, 99.997506605986576, -41.547548601706163, 100.10903732779029, -41.593631132805744), // sydney
    (-338688000, 1512093000, -338733000, 1512023000, -500.39917125602565, -646.25432146724214, -500.93480259652653, -646.99157797207439), // sydney
    (-338688000, 1512093000, -338598068, 1512093000, 999.99821429984564, 0.0, 1001.1126370469072, 0.0), // sydney
    (-338688000, 1512093000, -338628000, 1512213000, 667.10490075450823, 1108.0008227562673, 667.91307012870204, 1109.1966322000331), // sydney
    (-338688000, 1512093000, -338688000, 1509493000, -30.35332641095489, -24004.971832737515, 0.0, -24031.749182706162), // sydney
    (-353632610, 1491652300, -353632520, 1491652300, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // canberra
    (-353632610, 1491652300, -353632610, 1491652430, -7.739979546989519e-8, 1.1788316744993958, 0.0, 1.1801453936783265), // canberra
    (-353632610, 1491652300, -353633247, 1491653111, -7.083119839533971, 7.3540902591171304, -7.0910104278663867, 7.3622887437385278), // canberra
    (-353632610, 1491652300, -353623617, 1491647800, 99.99750478874383, -40.806166350951204, 100.10903732779029, -40.851414228693806), // canberra
    (-353632610, 1491652300, -353677610, 1491582300, -500.3996108382113, -634.72013419726946, -500.93480259652653, -635.4451935802464), // canberra
    (-353632610, 1491652300, -353542678, 1491652300, 999.99821429984564, 0.0, 1001.1126370469072, 0.0), // canberra
    (-353632610, 1491652300, -353572610, 1491772300, 667.10360808855814, 1088.2331791529188, 667.91307012870204, 1089.4054577852252), // canberra
    (-353632610, 1491652300, -353632610, 1489052300, -30.959935724161207, -23576.60638636798, 0.0, -23602.90787356653), // canberra
    (-165000000, 1799999500, -164999910, 1799999500, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // fiji_dateline
    (-165000000, 1799999500, -165000000, 1799999630, -4.465785077145572e-8, 1.3860065710923108, 0.0, 1.3875511711009063), // fiji_dateline
    (-165000000, 1799999500, -165000637, -1799999689, -7.0831185652721988, 8.6465458383059687, -7.0910104278663867, 8.6561831882199768), // fiji_dateline
    (-165000000, 1799999500, -164991007, 1799995000, 99.997544022001393, -47.977373593602218, 100.10903732779029, -48.030729113883319), // fiji_dateline
    (-165000000, 1799999500, -165045000, 1799929500, -500.39011887787126, -746.29386630628272, -500.93480259652653, -747.13424673558465), // fiji_dateline
    (-165000000, 1799999500, -164910068, 1799999500, 999.99821429984564, 0.0, 1001.1126370469072, 0.0), // fiji_dateline
    (-165000000, 1799999500, -164940000, -1799880500, 667.13151151145385, 1279.4303615145929, 667.91307012870204, 1280.8363289579997), // fiji_dateline
    (-165000000, 1799999500, -165000000, 1797399500, -17.863166016688672, -27720.123747696441, 0.0, -27751.023422018127), // fiji_dateline
    (520000000, -1799998000, 520000090, -1799998000, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // dateline_west
    (520000000, -1799998000, 520000000, -1799997870, 7.9559706452217377e-8, 0.88995962362732122, 0.0, 0.89095141664690754), // dateline_west
    (520000000, -1799998000, 519999363, -1799997189, -7.0831137309182141, 5.5519867832828617, -7.0910104278663867, 5.5581701000427139), // dateline_west
    (520000000, -1799998000, 520008993, 1799997500, 99.997692860343672, -30.80567577396669, 100.10903732779029, -30.840316171388252), // dateline_west
    (520000000, -1799998000, 519955000, 1799932000, -500.35410044634192, -479.25719953059385, -500.93480259652653, -479.7671835495388), // dateline_west
    (520000000, -1799998000, 520089932, -1799998000, 999.99821429984564, 0.0, 1001.1126370469072, 0.0), // dateline_west
    (520000000, -1799998000, 520060000, -1799878000, 667.23734314837395, 821.39107425316365, 667.91307012870204, 822.36157477978197), // dateline_west
    (520000000, -1799998000, 520000000, 1797402000, 31.823869369456643, -17799.154539737964, 0.0, -17819.028332938151), // dateline_west
    (0, 0, 90, 0, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // equator
    (0, 0, 0, 130, -7.3049754956911523e-52, 1.4455340463792636, 0.0, 1.4471449852788544), // equator
    (0, 0, -637, 811, -7.0831168272607568, 9.0179085508699981, -7.0910104278663867, 9.0279583312382277), // equator
    (0, 0, 8993, -4500, 99.997597532479732, -50.037716985942394, 100.10903732779029, -50.093480258110047), // equator
    (0, 0, -45000, -70000, -500.37717114530707, -778.36448491146333, -500.93480259652653, -779.2319145493156), // equator
    (0, 0, 89932, 0, 999.99821429984564, 0.0, 1001.1126370469072, 0.0), // equator
    (0, 0, 60000, 120000, 667.16956474490771, 1334.3391148571495, 667.91307012870204, 1335.8261384262825), // equator
    (0, 0, 0, -2600000, -1.4609950991382305e-47, -28910.680927585272, 0.0, -28942.899705577088), // equator
    (696000000, 189000000, 696000090, 189000000, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // tromso
    (696000000, 189000000, 696000000, 189000130, 5.3577430092169725e-8, 0.5038727620198039, 0.0, 0.50443429029014843), // tromso
    (696000000, 189000000, 695999363, 189000811, -7.0831147421044633, 3.1434002432161854, -7.0910104278663867, 3.1468986224316406), // tromso
    (696000000, 189000000, 696008993, 188995500, 99.997661726675378, -17.441013331074375, 100.10903732779029, -17.46081849993434), // tromso
    (696000000, 189000000, 695955000, 188930000, -500.36163248673156, -271.3733999636518, -500.93480259652653, -271.6471449646356), // tromso
    (696000000, 189000000, 696089932, 189000000, 999.99821429984564, 0.0, 1001.1126370469072, 0.0), // tromso
    (696000000, 189000000, 696060000, 189120000, 667.21519937951973, 464.98234612707622, 667.91307012870204, 465.56609497341033), // tromso
    (696000000, 189000000, 696000000, 186400000, 21.430944197772992, -10077.42485664626, 0.0, -10088.685805802969), // tromso
];

fn point(lat_e7: i32, lon_e7: i32) -> GeoPoint {
    GeoPoint::from_mavlink(lat_e7, lon_e7, 0).unwrap()
}

#[test]
fn px4_matches_reference_pairs_to_a_millimetre() {
    let mut worst: f64 = 0.0;
    for &(la0, lo0, la, lo, n, e, _, _) in PAIRS {
        let got = Projection::Px4.project(&point(la0, lo0), &point(la, lo));
        let err = (got.x - n).hypot(got.y - e);
        worst = worst.max(err);
        assert!(err < 1e-3, "origin ({la0}, {lo0}) point ({la}, {lo}): got {got}, want ({n}, {e}), error {err} m");
    }
    // The two formulas agree far better than a millimetre; a regression in
    // either the acos handling near the reference or the longitude wrap
    // would show here long before it reached a millimetre.
    assert!(worst < 1e-5, "worst error {worst} m");
}

#[test]
fn ardupilot_matches_reference_pairs_to_a_millimetre() {
    let mut worst: f64 = 0.0;
    for &(la0, lo0, la, lo, _, _, n, e) in PAIRS {
        let got = Projection::ArduPilot.project(&point(la0, lo0), &point(la, lo));
        let err = (got.x - n).hypot(got.y - e);
        worst = worst.max(err);
        assert!(err < 1e-3, "origin ({la0}, {lo0}) point ({la}, {lo}): got {got}, want ({n}, {e}), error {err} m");
    }
    assert!(worst < 1e-6, "worst error {worst} m");
}

#[test]
fn the_projections_differ_as_their_definitions_say() {
    // 10-30 km due east: PX4's great circle bends north of the parallel
    // (tens of metres), ArduPilot's stays on it; and ArduPilot's earth is
    // bigger (6,378,100 m against 6,371,000 m), by 0.11 %.
    let &(la0, lo0, la, lo, pn, _, an, _) = PAIRS.iter().find(|p| p.0 == 473977420 && p.2 == 473977420 && p.3 == 82855940).unwrap();
    let px4 = Projection::Px4.project(&point(la0, lo0), &point(la, lo));
    let ap = Projection::ArduPilot.project(&point(la0, lo0), &point(la, lo));
    assert!(px4.x > 30.0 && (px4.x - pn).abs() < 1e-3);
    assert_eq!(ap.x, an);
    let north_1km = Projection::Px4.project(&point(0, 0), &point(89932, 0)).x;
    let north_1km_ap = Projection::ArduPilot.project(&point(0, 0), &point(89932, 0)).x;
    assert!(((north_1km_ap / north_1km) - 6_378_100.0 / 6_371_000.0).abs() < 1e-9);
}

#[test]
fn hand_worked_numbers() {
    // One arc-minute of latitude on PX4's sphere: 6371000 * pi / 10800 m.
    let o = GeoPoint::new(10.0, 20.0, 0.0).unwrap();
    let p = GeoPoint::new(10.0 + 1.0 / 60.0, 20.0, 0.0).unwrap();
    let want = 6_371_000.0 * std::f64::consts::PI / 10_800.0; // 1853.2487... m
    assert!((Projection::Px4.project(&o, &p).x - want).abs() < 1e-6);
    assert!(Projection::Px4.project(&o, &p).y.abs() < 1e-9);
    // ArduPilot, 100 units of 1e-7 degree of latitude = 1.1131884502145034 m.
    let o = point(-350_000_000, 1_490_000_000);
    assert!((Projection::ArduPilot.project(&o, &point(-349_999_900, 1_490_000_000)).x - 1.113_188_450_214_503_4).abs() < 1e-9);
    // At 60 degrees (cos = 1/2 exactly at the mean latitude), 200 units of
    // longitude east = 200 * 0.011131884502145034 / 2 m.
    let o = point(600_000_000, 0);
    let e = Projection::ArduPilot.project(&o, &point(600_000_000, 200)).y;
    assert!((e - 1.113_188_450_214_503_4).abs() < 1e-9, "{e}");
    // Across the 180-degree meridian: from 179.99999 E to 179.99999 W is
    // 200 units east, not 3,599,999,800 west.
    let o = point(0, 1_799_999_900);
    let e = Projection::ArduPilot.project(&o, &point(0, -1_799_999_900)).y;
    assert!((e - 2.226_376_900_429_006_8).abs() < 1e-9, "{e}");
    let e = Projection::Px4.project(&GeoPoint::new(0.0, 179.99999, 0.0).unwrap(), &GeoPoint::new(0.0, -179.99999, 0.0).unwrap()).y;
    assert!((e - 2.0 * 6_371_000.0 * 1e-5_f64.to_radians()).abs() < 1e-6, "{e}");
}

#[test]
fn round_trips_to_the_millimetre() {
    for &(la0, lo0, la, lo, _, _, _, _) in PAIRS {
        let o = GeoPoint::from_mavlink(la0, lo0, 488_000).unwrap();
        let p = GeoPoint::from_mavlink(la, lo, 512_345).unwrap();
        for proj in [Projection::Px4, Projection::ArduPilot] {
            let ned = proj.project(&o, &p);
            assert!((ned.z - -24.345).abs() < 1e-9);
            let back = proj.unproject(&o, &ned);
            let again = proj.project(&o, &back);
            assert!((again - ned).norm() < 1e-3, "{proj:?} {o:?} -> {p:?}: {ned} vs {again}");
            // And in degrees: 1 mm is about 9e-9 degree of latitude.
            assert!((back.lat_deg - p.lat_deg).abs() < 1e-8, "{proj:?}: {back:?} vs {p:?}");
            let dlon = (back.lon_deg - p.lon_deg + 540.0).rem_euclid(360.0) - 180.0;
            assert!(dlon.abs() * p.lat_deg.to_radians().cos() < 1e-8, "{proj:?}: {back:?} vs {p:?}");
            assert!((back.alt_m - p.alt_m).abs() < 1e-9);
            back.validate().unwrap();
        }
    }
}

#[test]
fn near_the_reference_point_px4_is_exact_to_the_micrometre() {
    // acos loses precision within metres of the reference; PX4's form does
    // not let that reach the result. 1 mm and 1 cm displacements.
    let o = GeoPoint::new(47.397742, 8.545594, 0.0).unwrap();
    for ned in [Vector3::new(0.001, 0.0, 0.0), Vector3::new(0.0, 0.01, 0.0), Vector3::new(-0.003, 0.004, 0.0)] {
        let p = Projection::Px4.unproject(&o, &ned);
        let again = Projection::Px4.project(&o, &p);
        assert!((again - ned).norm() < 1e-6, "{ned} -> {again}");
    }
}
