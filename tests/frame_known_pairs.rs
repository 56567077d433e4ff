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
type Pair = (i32, i32, i32, i32, f64, f64, f64, f64);

#[rustfmt::skip]
const PAIRS: &[Pair] = &[
    (473977420, 85455940, 473977510, 85455940, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // zurich
    (473977420, 85455940, 473977420, 85456070, 8.17082892351796e-08, 0.9784891924416523, 0.0, 0.979579645002689), // zurich
    (473977420, 85455940, 473976783, 85456751, -7.0831136472995535, 6.104274572599679, -7.091010427866387, 6.111073633198096), // zurich
    (473977420, 85455940, 473986413, 85451440, 99.99769543515448, -33.87020164093475, 100.10903732779029, -33.908236802774326), // zurich
    (473977420, 85455940, 473932420, 85385940, -500.35347787862565, -526.9237920374417, -500.93480259652654, -527.488486310841), // zurich
    (473977420, 85455940, 474067352, 85455940, 999.9982142998456, 0.0, 1001.1126370469073, 0.0), // zurich
    (473977420, 85455940, 474037420, 85575940, 667.2391754379469, 903.1179337990845, 667.9130701287021, 904.1758798954221), // zurich
    (473977420, 85455940, 473977420, 82855940, 32.68331100536882, -19569.747459398997, 0.0, -19591.59290005378), // zurich
    (-338688000, 1512093000, -338687910, 1512093000, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // sydney
    (-338688000, 1512093000, -338688000, 1512093130, -7.58832666950036e-08, 1.2002498709883864, 0.0, 1.2015874591353082), // sydney
    (-338688000, 1512093000, -338688637, 1512093811, -7.083119780513325, 7.487707069345792, -7.091010427866387, 7.4960543521214245), // sydney
    (-338688000, 1512093000, -338679007, 1512088500, 99.99750660598657, -41.54754860170616, 100.10903732779029, -41.59363113280575), // sydney
    (-338688000, 1512093000, -338733000, 1512023000, -500.3991712560256, -646.2543214672421, -500.93480259652654, -646.9915779720744), // sydney
    (-338688000, 1512093000, -338598068, 1512093000, 999.9982142998456, 0.0, 1001.1126370469073, 0.0), // sydney
    (-338688000, 1512093000, -338628000, 1512213000, 667.1049007545082, 1108.0008227562673, 667.9130701287021, 1109.196632200033), // sydney
    (-338688000, 1512093000, -338688000, 1509493000, -30.35332641095489, -24004.971832737516, 0.0, -24031.74918270616), // sydney
    (-353632610, 1491652300, -353632520, 1491652300, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // canberra
    (-353632610, 1491652300, -353632610, 1491652430, -7.73997954698952e-08, 1.1788316744993959, 0.0, 1.1801453936783266), // canberra
    (-353632610, 1491652300, -353633247, 1491653111, -7.083119839533971, 7.354090259117131, -7.091010427866387, 7.362288743738528), // canberra
    (-353632610, 1491652300, -353623617, 1491647800, 99.99750478874383, -40.8061663509512, 100.10903732779029, -40.851414228693805), // canberra
    (-353632610, 1491652300, -353677610, 1491582300, -500.3996108382113, -634.7201341972694, -500.93480259652654, -635.4451935802464), // canberra
    (-353632610, 1491652300, -353542678, 1491652300, 999.9982142998456, 0.0, 1001.1126370469073, 0.0), // canberra
    (-353632610, 1491652300, -353572610, 1491772300, 667.1036080885582, 1088.2331791529189, 667.9130701287021, 1089.4054577852253), // canberra
    (-353632610, 1491652300, -353632610, 1489052300, -30.95993572416121, -23576.60638636798, 0.0, -23602.90787356653), // canberra
    (-165000000, 1799999500, -164999910, 1799999500, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // fiji_dateline
    (-165000000, 1799999500, -165000000, 1799999630, -4.465785077145572e-08, 1.3860065710923108, 0.0, 1.3875511711009063), // fiji_dateline
    (-165000000, 1799999500, -165000637, -1799999689, -7.083118565272199, 8.646545838305968, -7.091010427866387, 8.656183188219977), // fiji_dateline
    (-165000000, 1799999500, -164991007, 1799995000, 99.99754402200139, -47.977373593602216, 100.10903732779029, -48.03072911388332), // fiji_dateline
    (-165000000, 1799999500, -165045000, 1799929500, -500.39011887787126, -746.2938663062827, -500.93480259652654, -747.1342467355846), // fiji_dateline
    (-165000000, 1799999500, -164910068, 1799999500, 999.9982142998456, 0.0, 1001.1126370469073, 0.0), // fiji_dateline
    (-165000000, 1799999500, -164940000, -1799880500, 667.1315115114538, 1279.430361514593, 667.9130701287021, 1280.8363289579997), // fiji_dateline
    (-165000000, 1799999500, -165000000, 1797399500, -17.863166016688673, -27720.12374769644, 0.0, -27751.023422018126), // fiji_dateline
    (520000000, -1799998000, 520000090, -1799998000, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // dateline_west
    (520000000, -1799998000, 520000000, -1799997870, 7.955970645221738e-08, 0.8899596236273212, 0.0, 0.8909514166469076), // dateline_west
    (520000000, -1799998000, 519999363, -1799997189, -7.083113730918214, 5.551986783282862, -7.091010427866387, 5.558170100042714), // dateline_west
    (520000000, -1799998000, 520008993, 1799997500, 99.99769286034368, -30.80567577396669, 100.10903732779029, -30.840316171388253), // dateline_west
    (520000000, -1799998000, 519955000, 1799932000, -500.35410044634193, -479.2571995305938, -500.93480259652654, -479.7671835495388), // dateline_west
    (520000000, -1799998000, 520089932, -1799998000, 999.9982142998456, 0.0, 1001.1126370469073, 0.0), // dateline_west
    (520000000, -1799998000, 520060000, -1799878000, 667.237343148374, 821.3910742531637, 667.9130701287021, 822.361574779782), // dateline_west
    (520000000, -1799998000, 520000000, 1797402000, 31.823869369456645, -17799.154539737963, 0.0, -17819.02833293815), // dateline_west
    (0, 0, 90, 0, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // equator
    (0, 0, 0, 130, -7.304975495691152e-52, 1.4455340463792636, 0.0, 1.4471449852788545), // equator
    (0, 0, -637, 811, -7.083116827260757, 9.017908550869999, -7.091010427866387, 9.027958331238228), // equator
    (0, 0, 8993, -4500, 99.99759753247973, -50.037716985942396, 100.10903732779029, -50.09348025811005), // equator
    (0, 0, -45000, -70000, -500.37717114530705, -778.3644849114634, -500.93480259652654, -779.2319145493155), // equator
    (0, 0, 89932, 0, 999.9982142998456, 0.0, 1001.1126370469073, 0.0), // equator
    (0, 0, 60000, 120000, 667.1695647449077, 1334.3391148571495, 667.9130701287021, 1335.8261384262826), // equator
    (0, 0, 0, -2600000, -1.4609950991382306e-47, -28910.680927585272, 0.0, -28942.89970557709), // equator
    (696000000, 189000000, 696000090, 189000000, 1.0007543398010286, 0.0, 1.0018696051930531, 0.0), // tromso
    (696000000, 189000000, 696000000, 189000130, 5.357743009216973e-08, 0.5038727620198039, 0.0, 0.5044342902901484), // tromso
    (696000000, 189000000, 695999363, 189000811, -7.083114742104463, 3.1434002432161856, -7.091010427866387, 3.1468986224316406), // tromso
    (696000000, 189000000, 696008993, 188995500, 99.99766172667537, -17.441013331074377, 100.10903732779029, -17.46081849993434), // tromso
    (696000000, 189000000, 695955000, 188930000, -500.36163248673154, -271.3733999636518, -500.93480259652654, -271.6471449646356), // tromso
    (696000000, 189000000, 696089932, 189000000, 999.9982142998456, 0.0, 1001.1126370469073, 0.0), // tromso
    (696000000, 189000000, 696060000, 189120000, 667.2151993795197, 464.9823461270762, 667.9130701287021, 465.5660949734103), // tromso
    (696000000, 189000000, 696000000, 186400000, 21.43094419777299, -10077.42485664626, 0.0, -10088.685805802968), // tromso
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
        assert!(
            err < 1e-3,
            "origin ({la0}, {lo0}) point ({la}, {lo}): got {got}, want ({n}, {e}), error {err} m"
        );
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
        assert!(
            err < 1e-3,
            "origin ({la0}, {lo0}) point ({la}, {lo}): got {got}, want ({n}, {e}), error {err} m"
        );
    }
    assert!(worst < 1e-6, "worst error {worst} m");
}

#[test]
fn the_projections_differ_as_their_definitions_say() {
    // 10-30 km due east: PX4's great circle bends north of the parallel
    // (tens of metres), ArduPilot's stays on it; and ArduPilot's earth is
    // bigger (6,378,100 m against 6,371,000 m), by 0.11 %.
    let &(la0, lo0, la, lo, pn, _, an, _) = PAIRS
        .iter()
        .find(|p| p.0 == 473977420 && p.2 == 473977420 && p.3 == 82855940)
        .unwrap();
    let px4 = Projection::Px4.project(&point(la0, lo0), &point(la, lo));
    let ap = Projection::ArduPilot.project(&point(la0, lo0), &point(la, lo));
    assert!(px4.x > 30.0 && (px4.x - pn).abs() < 1e-3);
    assert_eq!(ap.x, an);
    let north_1km = Projection::Px4.project(&point(0, 0), &point(89932, 0)).x;
    let north_1km_ap = Projection::ArduPilot
        .project(&point(0, 0), &point(89932, 0))
        .x;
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
    assert!(
        (Projection::ArduPilot
            .project(&o, &point(-349_999_900, 1_490_000_000))
            .x
            - 1.113_188_450_214_503_4)
            .abs()
            < 1e-9
    );
    // At 60 degrees (cos = 1/2 exactly at the mean latitude), 200 units of
    // longitude east = 200 * 0.011131884502145034 / 2 m.
    let o = point(600_000_000, 0);
    let e = Projection::ArduPilot
        .project(&o, &point(600_000_000, 200))
        .y;
    assert!((e - 1.113_188_450_214_503_4).abs() < 1e-9, "{e}");
    // Across the 180-degree meridian: from 179.99999 E to 179.99999 W is
    // 200 units east, not 3,599,999,800 west.
    let o = point(0, 1_799_999_900);
    let e = Projection::ArduPilot
        .project(&o, &point(0, -1_799_999_900))
        .y;
    assert!((e - 2.226_376_900_429_006_8).abs() < 1e-9, "{e}");
    let e = Projection::Px4
        .project(
            &GeoPoint::new(0.0, 179.99999, 0.0).unwrap(),
            &GeoPoint::new(0.0, -179.99999, 0.0).unwrap(),
        )
        .y;
    assert!(
        (e - 2.0 * 6_371_000.0 * 1e-5_f64.to_radians()).abs() < 1e-6,
        "{e}"
    );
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
            assert!(
                (again - ned).norm() < 1e-3,
                "{proj:?} {o:?} -> {p:?}: {ned} vs {again}"
            );
            // And in degrees: 1 mm is about 9e-9 degree of latitude.
            assert!(
                (back.lat_deg - p.lat_deg).abs() < 1e-8,
                "{proj:?}: {back:?} vs {p:?}"
            );
            let dlon = (back.lon_deg - p.lon_deg + 540.0).rem_euclid(360.0) - 180.0;
            assert!(
                dlon.abs() * p.lat_deg.to_radians().cos() < 1e-8,
                "{proj:?}: {back:?} vs {p:?}"
            );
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
    for ned in [
        Vector3::new(0.001, 0.0, 0.0),
        Vector3::new(0.0, 0.01, 0.0),
        Vector3::new(-0.003, 0.004, 0.0),
    ] {
        let p = Projection::Px4.unproject(&o, &ned);
        let again = Projection::Px4.project(&o, &p);
        assert!((again - ned).norm() < 1e-6, "{ned} -> {again}");
    }
}
