//! Geodetic projections the simulated autopilots use between their local NED
//! frame and latitude/longitude (SPEC section 3.1).
//!
//! - PX4: azimuthal equidistant projection on a sphere of radius
//!   [`PX4_EARTH_RADIUS_M`] (6,371,000 m) around the reference point.
//! - ArduPilot: a flat scaling of [`AP_METRES_PER_E7_DEG`] metres per 1e-7
//!   degree of latitude, and the same times cos(latitude) for longitude, with
//!   the latitude taken half way between the two points (as
//!   `Location::get_distance_NE` and `Location::offset` do in current
//!   ArduPilot).
//!
//! The daemon has its own, deliberately independent implementation of these;
//! nothing here is shared with it.
//!
//! Units: degrees for latitude/longitude, metres for offsets (north, east),
//! metres above mean sea level for altitude.

use crate::vehicle::Personality;

/// Earth radius PX4's `map_projection` uses, metres.
pub const PX4_EARTH_RADIUS_M: f64 = 6_371_000.0;

/// ArduPilot's `LOCATION_SCALING_FACTOR`: metres per 1e-7 degree of latitude.
pub const AP_METRES_PER_E7_DEG: f64 = 0.011_131_884_502_145_034;

/// A point on the Earth: latitude and longitude in degrees (WGS-84), altitude
/// in metres above mean sea level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoPoint {
    /// Latitude, degrees, north positive.
    pub lat_deg: f64,
    /// Longitude, degrees, east positive.
    pub lon_deg: f64,
    /// Altitude, metres above mean sea level.
    pub alt_m: f64,
}

impl GeoPoint {
    /// Latitude in MAVLink's integer encoding, 1e-7 degrees.
    pub fn lat_e7(&self) -> i32 {
        to_e7(self.lat_deg)
    }

    /// Longitude in MAVLink's integer encoding, 1e-7 degrees.
    pub fn lon_e7(&self) -> i32 {
        to_e7(self.lon_deg)
    }

    /// Altitude in MAVLink's integer encoding, millimetres AMSL.
    pub fn alt_mm(&self) -> i32 {
        let mm = (self.alt_m * 1000.0).round();
        mm.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }
}

fn to_e7(deg: f64) -> i32 {
    let v = (deg * 1e7).round();
    v.clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// The point `north_m`, `east_m` metres from `reference` in the local
/// tangent frame of `reference`, as `personality`'s projection places it.
/// The altitude is `reference`'s.
pub fn offset(
    personality: Personality,
    reference: GeoPoint,
    north_m: f64,
    east_m: f64,
) -> GeoPoint {
    match personality {
        Personality::Px4 => px4_reproject(reference, north_m, east_m),
        Personality::ArduPilot => ap_offset(reference, north_m, east_m),
    }
}

/// The (north, east) offset in metres of `point` from `reference`, as
/// `personality`'s projection measures it. The inverse of [`offset`].
pub fn distance_ne(personality: Personality, reference: GeoPoint, point: GeoPoint) -> (f64, f64) {
    match personality {
        Personality::Px4 => px4_project(reference, point),
        Personality::ArduPilot => ap_distance_ne(reference, point),
    }
}

/// PX4 `map_projection_reproject`: local (north, east) metres to lat/lon.
fn px4_reproject(reference: GeoPoint, north_m: f64, east_m: f64) -> GeoPoint {
    let lat0 = reference.lat_deg.to_radians();
    let lon0 = reference.lon_deg.to_radians();
    let x = north_m / PX4_EARTH_RADIUS_M;
    let y = east_m / PX4_EARTH_RADIUS_M;
    let c = (x * x + y * y).sqrt();
    let (lat, lon) = if c > 0.0 {
        let (sin_c, cos_c) = c.sin_cos();
        let (sin_lat0, cos_lat0) = lat0.sin_cos();
        let lat = (cos_c * sin_lat0 + x * sin_c * cos_lat0 / c)
            .clamp(-1.0, 1.0)
            .asin();
        let lon = lon0 + (y * sin_c).atan2(c * cos_lat0 * cos_c - x * sin_lat0 * sin_c);
        (lat, lon)
    } else {
        (lat0, lon0)
    };
    GeoPoint {
        lat_deg: lat.to_degrees(),
        lon_deg: lon.to_degrees(),
        alt_m: reference.alt_m,
    }
}

/// PX4 `map_projection_project`: lat/lon to local (north, east) metres.
fn px4_project(reference: GeoPoint, point: GeoPoint) -> (f64, f64) {
    let lat0 = reference.lat_deg.to_radians();
    let lon0 = reference.lon_deg.to_radians();
    let lat = point.lat_deg.to_radians();
    let lon = point.lon_deg.to_radians();
    let (sin_lat0, cos_lat0) = lat0.sin_cos();
    let (sin_lat, cos_lat) = lat.sin_cos();
    let d_lon = lon - lon0;
    let cos_d_lon = d_lon.cos();
    let arg = (sin_lat0 * sin_lat + cos_lat0 * cos_lat * cos_d_lon).clamp(-1.0, 1.0);
    let c = arg.acos();
    let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
    let north = k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * cos_d_lon) * PX4_EARTH_RADIUS_M;
    let east = k * cos_lat * d_lon.sin() * PX4_EARTH_RADIUS_M;
    (north, east)
}

/// ArduPilot's longitude scale: cos(latitude), never below 0.01.
fn ap_longitude_scale(lat_deg: f64) -> f64 {
    lat_deg.to_radians().cos().max(0.01)
}

/// ArduPilot `Location::offset`.
fn ap_offset(reference: GeoPoint, north_m: f64, east_m: f64) -> GeoPoint {
    let dlat_e7 = north_m / AP_METRES_PER_E7_DEG;
    let mid_lat_deg = reference.lat_deg + dlat_e7 * 0.5e-7;
    let dlon_e7 = east_m / (AP_METRES_PER_E7_DEG * ap_longitude_scale(mid_lat_deg));
    GeoPoint {
        lat_deg: reference.lat_deg + dlat_e7 * 1e-7,
        lon_deg: reference.lon_deg + dlon_e7 * 1e-7,
        alt_m: reference.alt_m,
    }
}

/// ArduPilot `Location::get_distance_NE`.
fn ap_distance_ne(reference: GeoPoint, point: GeoPoint) -> (f64, f64) {
    let dlat_e7 = (point.lat_deg - reference.lat_deg) * 1e7;
    let dlon_e7 = (point.lon_deg - reference.lon_deg) * 1e7;
    let mid_lat_deg = 0.5 * (point.lat_deg + reference.lat_deg);
    (
        dlat_e7 * AP_METRES_PER_E7_DEG,
        dlon_e7 * AP_METRES_PER_E7_DEG * ap_longitude_scale(mid_lat_deg),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const ZURICH: GeoPoint = GeoPoint {
        lat_deg: 47.397_742,
        lon_deg: 8.545_594,
        alt_m: 488.0,
    };

    #[test]
    fn both_projections_round_trip_to_a_millimetre() {
        for p in [Personality::Px4, Personality::ArduPilot] {
            for (n, e) in [
                (0.0, 0.0),
                (5.0, 0.0),
                (0.0, 5.0),
                (-120.0, 830.0),
                (2500.0, -1700.0),
            ] {
                let g = offset(p, ZURICH, n, e);
                let (n2, e2) = distance_ne(p, ZURICH, g);
                assert!(
                    (n - n2).abs() < 1e-3 && (e - e2).abs() < 1e-3,
                    "{p:?} {n},{e} -> {n2},{e2}"
                );
            }
        }
    }

    #[test]
    fn ardupilot_scaling_is_the_documented_constant() {
        // 1000 units of 1e-7 degree of latitude are 11.131884502145034 m.
        let g = GeoPoint {
            lat_deg: ZURICH.lat_deg + 1000e-7,
            ..ZURICH
        };
        let (n, e) = distance_ne(Personality::ArduPilot, ZURICH, g);
        assert!((n - 11.131_884_502_145_034).abs() < 1e-6, "n = {n}");
        assert!(e.abs() < 1e-9);
        // Longitude shrinks by cos(latitude).
        let g = GeoPoint {
            lon_deg: ZURICH.lon_deg + 1000e-7,
            ..ZURICH
        };
        let (_, e) = distance_ne(Personality::ArduPilot, ZURICH, g);
        let expect = 11.131_884_502_145_034 * ZURICH.lat_deg.to_radians().cos();
        assert!((e - expect).abs() < 1e-6, "e = {e}, expect {expect}");
    }

    #[test]
    fn px4_uses_a_sphere_of_6371_km() {
        // Straight north along a meridian the azimuthal equidistant distance
        // is exactly the arc length on the sphere.
        let g = GeoPoint {
            lat_deg: ZURICH.lat_deg + 0.01,
            ..ZURICH
        };
        let (n, e) = distance_ne(Personality::Px4, ZURICH, g);
        let arc = 0.01_f64.to_radians() * PX4_EARTH_RADIUS_M;
        assert!((n - arc).abs() < 1e-6, "n = {n}, arc = {arc}");
        assert!(e.abs() < 1e-6);
    }

    #[test]
    fn the_two_projections_differ_measurably_far_away() {
        // At kilometres the two autopilots disagree by more than centimetres,
        // which is why the daemon must use the vehicle's own projection.
        let (n_px4, _) = distance_ne(
            Personality::Px4,
            ZURICH,
            offset(Personality::ArduPilot, ZURICH, 5000.0, 0.0),
        );
        assert!((n_px4 - 5000.0).abs() > 0.05, "n_px4 = {n_px4}");
    }
}
