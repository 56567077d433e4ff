//! The shared frame (SPEC section 3.1): WGS-84 points, the two autopilots'
//! local projections, and each vehicle's estimator frame shifted into the
//! fleet frame.
//!
//! Every vehicle reports `LOCAL_POSITION_NED` relative to its own estimator
//! origin (announced in `GPS_GLOBAL_ORIGIN`), not relative to the fleet. This
//! module owns the one number that fixes that: the **offset** of the
//! vehicle's origin in the fleet frame, so that
//! `fleet_pos = local_pos + offset` (NED metres). The offset is either
//! configured, or computed from the vehicle's `GPS_GLOBAL_ORIGIN` with the
//! projection that vehicle's autopilot itself uses ([`Projection`]), so that
//! the fleet frame agrees with the autopilot's own arithmetic to millimetres
//! near the origin.
//!
//! The constant offset is exact for ArduPilot's north axis and a first-order
//! model otherwise: both projections bend (PX4's great circles, ArduPilot's
//! cosine of the mean latitude), so `project(o_v, p) + project(f, o_v)`
//! differs from `project(f, p)` by about `|o_v| |p| tan(lat) / R`. With
//! origins within 50 m of the fleet origin and positions within 500 m that
//! is below 2 cm up to 60 degrees of latitude (tested); at 69 degrees with
//! origins 150 m apart and a vehicle 475 m away it reaches 3 cm.
//!
//! Pure maths and a small state machine: no I/O, no clock.
//!
//! Conventions: latitude and longitude in degrees (WGS-84), altitude in
//! metres above mean sea level, **up-positive**; local and fleet vectors are
//! NED (north, east, down) in metres, `down = -(alt - alt_origin)`.

use nalgebra::Vector3;
use thiserror::Error;

/// Radius of the sphere PX4's map projection uses, metres
/// (`CONSTANTS_RADIUS_OF_EARTH` in PX4's geo library).
pub const PX4_EARTH_RADIUS_M: f64 = 6_371_000.0;

/// ArduPilot's `LOCATION_SCALING_FACTOR`: metres per 1e-7 degree of latitude
/// (1e-7 deg in radians times ArduPilot's earth radius of 6,378,100 m).
pub const ARDUPILOT_SCALING_M_PER_E7: f64 = 0.011_131_884_502_145_034;

/// ArduPilot clamps its longitude scale (cosine of latitude) at this floor so
/// that it never divides by zero near the poles.
pub const ARDUPILOT_MIN_LONGITUDE_SCALE: f64 = 0.01;

/// A vehicle origin farther than this from the fleet origin (horizontal
/// metres) is refused: it is a garbage or unset origin (for example 0/0,
/// "Null Island"), not a formation, and the offset model of this module
/// (a constant shift) is only centimetre-exact over a few kilometres.
pub const MAX_ORIGIN_DISTANCE_M: f64 = 100_000.0;

/// A point on the WGS-84 ellipsoid with an altitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoPoint {
    /// Latitude, degrees, north-positive, in `[-90, 90]`.
    pub lat_deg: f64,
    /// Longitude, degrees, east-positive, in `[-180, 180]`.
    pub lon_deg: f64,
    /// Altitude, metres above mean sea level, up-positive.
    pub alt_m: f64,
}

/// Why a geographic point was refused.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum FrameError {
    /// A coordinate is NaN or infinite.
    #[error("non-finite coordinate (lat {lat_deg}, lon {lon_deg}, alt {alt_m} m)")]
    NonFinite {
        /// Latitude as given, degrees.
        lat_deg: f64,
        /// Longitude as given, degrees.
        lon_deg: f64,
        /// Altitude as given, metres.
        alt_m: f64,
    },
    /// Latitude outside `[-90, 90]` degrees.
    #[error("latitude {0} deg is outside [-90, 90]")]
    LatitudeOutOfRange(f64),
    /// Longitude outside `[-180, 180]` degrees.
    #[error("longitude {0} deg is outside [-180, 180]")]
    LongitudeOutOfRange(f64),
}

impl GeoPoint {
    /// A checked point: finite, latitude in `[-90, 90]`, longitude in
    /// `[-180, 180]` (degrees; altitude metres AMSL, up-positive).
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Result<Self, FrameError> {
        let p = Self {
            lat_deg,
            lon_deg,
            alt_m,
        };
        p.validate()?;
        Ok(p)
    }

    /// The MAVLink integer encoding used by `GPS_GLOBAL_ORIGIN` (and
    /// `GLOBAL_POSITION_INT`): latitude and longitude in 1e-7 degrees,
    /// altitude in millimetres AMSL, up-positive.
    pub fn from_mavlink(lat_e7: i32, lon_e7: i32, alt_mm: i32) -> Result<Self, FrameError> {
        Self::new(
            f64::from(lat_e7) * 1e-7,
            f64::from(lon_e7) * 1e-7,
            f64::from(alt_mm) * 1e-3,
        )
    }

    /// Checks the invariants [`GeoPoint::new`] enforces.
    pub fn validate(&self) -> Result<(), FrameError> {
        if !(self.lat_deg.is_finite() && self.lon_deg.is_finite() && self.alt_m.is_finite()) {
            return Err(FrameError::NonFinite {
                lat_deg: self.lat_deg,
                lon_deg: self.lon_deg,
                alt_m: self.alt_m,
            });
        }
        if !(-90.0..=90.0).contains(&self.lat_deg) {
            return Err(FrameError::LatitudeOutOfRange(self.lat_deg));
        }
        if !(-180.0..=180.0).contains(&self.lon_deg) {
            return Err(FrameError::LongitudeOutOfRange(self.lon_deg));
        }
        Ok(())
    }
}

/// Wraps a longitude difference or value, degrees, into `[-180, 180)`.
fn wrap_deg_180(d: f64) -> f64 {
    if (-180.0..180.0).contains(&d) {
        // Already in range: returned bit for bit (the arithmetic below would
        // round it).
        return d;
    }
    let w = (d + 180.0).rem_euclid(360.0) - 180.0;
    // rem_euclid may round up to exactly 360 for tiny negative inputs.
    if w >= 180.0 {
        w - 360.0
    } else {
        w
    }
}

/// Which autopilot's local projection to use (each vehicle's own).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Projection {
    /// PX4's `MapProjection`: azimuthal equidistant on a sphere of radius
    /// [`PX4_EARTH_RADIUS_M`]. Distances along the great circle from the
    /// reference and azimuths from it are kept exactly.
    Px4,
    /// ArduPilot's `Location::get_distance_NE` / `offset` (as in current
    /// ArduPilot master, which takes the mean latitude): north =
    /// [`ARDUPILOT_SCALING_M_PER_E7`] per 1e-7 degree of latitude; east =
    /// the same times the cosine of the **mean** of the two latitudes
    /// (clamped at [`ARDUPILOT_MIN_LONGITUDE_SCALE`]), with the longitude
    /// difference wrapped into `[-180, 180)` degrees.
    ArduPilot,
}

impl Projection {
    /// `point` relative to `origin` in this projection: NED metres, with
    /// `down = -(point.alt_m - origin.alt_m)`.
    ///
    /// Meant for points within a few hundred kilometres of the origin; the
    /// output is finite for every valid pair of [`GeoPoint`]s.
    pub fn project(self, origin: &GeoPoint, point: &GeoPoint) -> Vector3<f64> {
        let down = -(point.alt_m - origin.alt_m);
        match self {
            Projection::Px4 => {
                let lat0 = origin.lat_deg.to_radians();
                let (sin_lat0, cos_lat0) = lat0.sin_cos();
                let lat = point.lat_deg.to_radians();
                let (sin_lat, cos_lat) = lat.sin_cos();
                let dlon = (point.lon_deg - origin.lon_deg).to_radians();
                let (sin_dlon, cos_dlon) = dlon.sin_cos();
                // Angular distance c from the reference. acos is imprecise
                // near the reference, but c enters only through
                // k = c / sin(c) = 1 + c^2/6 + ..., so the imprecision does
                // not reach the result; PX4 takes k = 1 when c is exactly 0.
                let cos_c = (sin_lat0 * sin_lat + cos_lat0 * cos_lat * cos_dlon).clamp(-1.0, 1.0);
                let c = cos_c.acos();
                let k = if c.abs() > 0.0 { c / c.sin() } else { 1.0 };
                let north = k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * cos_dlon);
                let east = k * cos_lat * sin_dlon;
                Vector3::new(north * PX4_EARTH_RADIUS_M, east * PX4_EARTH_RADIUS_M, down)
            }
            Projection::ArduPilot => {
                let dlat_e7 = (point.lat_deg - origin.lat_deg) * 1e7;
                let dlon_e7 = wrap_deg_180(point.lon_deg - origin.lon_deg) * 1e7;
                let mean_lat = 0.5 * (point.lat_deg + origin.lat_deg);
                let north = dlat_e7 * ARDUPILOT_SCALING_M_PER_E7;
                let east =
                    dlon_e7 * ARDUPILOT_SCALING_M_PER_E7 * ardupilot_longitude_scale(mean_lat);
                Vector3::new(north, east, down)
            }
        }
    }

    /// The inverse of [`Projection::project`]: the point at `ned` (metres)
    /// from `origin`. Longitude is wrapped into `[-180, 180)` degrees.
    ///
    /// For a non-finite `ned` the result is non-finite and fails
    /// [`GeoPoint::validate`]; it never panics.
    pub fn unproject(self, origin: &GeoPoint, ned: &Vector3<f64>) -> GeoPoint {
        let alt_m = origin.alt_m - ned.z;
        match self {
            Projection::Px4 => {
                let x = ned.x / PX4_EARTH_RADIUS_M;
                let y = ned.y / PX4_EARTH_RADIUS_M;
                let c = x.hypot(y);
                if c.abs() > 0.0 {
                    let lat0 = origin.lat_deg.to_radians();
                    let (sin_lat0, cos_lat0) = lat0.sin_cos();
                    let (sin_c, cos_c) = c.sin_cos();
                    let lat = (cos_c * sin_lat0 + x * sin_c * cos_lat0 / c)
                        .clamp(-1.0, 1.0)
                        .asin();
                    let dlon = (y * sin_c).atan2(c * cos_lat0 * cos_c - x * sin_lat0 * sin_c);
                    GeoPoint {
                        lat_deg: lat.to_degrees(),
                        lon_deg: wrap_deg_180(origin.lon_deg + dlon.to_degrees()),
                        alt_m,
                    }
                } else {
                    GeoPoint {
                        lat_deg: origin.lat_deg,
                        lon_deg: origin.lon_deg,
                        alt_m,
                    }
                }
            }
            Projection::ArduPilot => {
                let dlat_e7 = ned.x / ARDUPILOT_SCALING_M_PER_E7;
                let lat_deg = origin.lat_deg + dlat_e7 * 1e-7;
                // ArduPilot's offset() scales by the latitude halfway along,
                // which makes it the exact inverse of get_distance_NE.
                let scale = ardupilot_longitude_scale(origin.lat_deg + 0.5 * dlat_e7 * 1e-7);
                let dlon_e7 = ned.y / ARDUPILOT_SCALING_M_PER_E7 / scale;
                GeoPoint {
                    lat_deg,
                    lon_deg: wrap_deg_180(origin.lon_deg + dlon_e7 * 1e-7),
                    alt_m,
                }
            }
        }
    }
}

/// ArduPilot's `longitude_scale`: cos(latitude), never below
/// [`ARDUPILOT_MIN_LONGITUDE_SCALE`].
fn ardupilot_longitude_scale(lat_deg: f64) -> f64 {
    lat_deg
        .to_radians()
        .cos()
        .max(ARDUPILOT_MIN_LONGITUDE_SCALE)
}

/// Where a vehicle's offset into the fleet frame comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameSource {
    /// A fixed offset, NED metres: the position of the vehicle's estimator
    /// origin in the fleet frame. `GPS_GLOBAL_ORIGIN` is then only recorded.
    Configured(Vector3<f64>),
    /// The offset of the vehicle's `GPS_GLOBAL_ORIGIN` from the fleet origin,
    /// computed with the vehicle's autopilot's [`Projection`].
    GpsOrigin,
}

/// Why a `GPS_GLOBAL_ORIGIN` was not used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OriginRejection {
    /// The integer fields do not decode to a valid point.
    Invalid(FrameError),
    /// Farther than [`MAX_ORIGIN_DISTANCE_M`] (horizontal) from the fleet
    /// origin; the distance is given in metres.
    TooFar(f64),
}

/// What one `GPS_GLOBAL_ORIGIN` did to a [`VehicleFrame`]. Each is an
/// expected event for the caller to log (and, for [`OriginUpdate::Changed`],
/// to act on), never an error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OriginUpdate {
    /// The first origin: the offset (NED metres) is now known.
    Initial {
        /// The vehicle's origin.
        origin: GeoPoint,
        /// Its position in the fleet frame, NED metres.
        offset: Vector3<f64>,
    },
    /// The same integer fields as last time: nothing changed.
    Unchanged,
    /// A different origin (an estimator reset): the new offset is applied
    /// from now on. Positions the vehicle reported before this message were
    /// relative to the old origin.
    Changed {
        /// The previous origin.
        old_origin: GeoPoint,
        /// The new origin.
        new_origin: GeoPoint,
        /// The previous offset, NED metres.
        old_offset: Vector3<f64>,
        /// The new offset, NED metres.
        new_offset: Vector3<f64>,
    },
    /// The offset is configured ([`FrameSource::Configured`]): the origin is
    /// recorded (see [`VehicleFrame::origin`]) but does not move the vehicle.
    Recorded {
        /// The vehicle's origin.
        origin: GeoPoint,
    },
    /// The origin was refused; the frame keeps its previous state.
    Rejected(OriginRejection),
}

/// One vehicle's estimator frame relative to the fleet frame.
#[derive(Debug, Clone)]
pub struct VehicleFrame {
    source: FrameSource,
    projection: Projection,
    fleet_origin: GeoPoint,
    /// Last accepted `GPS_GLOBAL_ORIGIN`, integer fields and decoded point.
    origin: Option<((i32, i32, i32), GeoPoint)>,
    offset: Option<Vector3<f64>>,
}

impl VehicleFrame {
    /// A vehicle flown by an autopilot using `projection`, in a fleet whose
    /// frame is centred on `fleet_origin`. With a configured source whose
    /// offset is not finite this fails with [`FrameError::NonFinite`].
    pub fn new(
        source: FrameSource,
        projection: Projection,
        fleet_origin: GeoPoint,
    ) -> Result<Self, FrameError> {
        fleet_origin.validate()?;
        let offset = match source {
            FrameSource::Configured(v) => {
                if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
                    return Err(FrameError::NonFinite {
                        lat_deg: v.x,
                        lon_deg: v.y,
                        alt_m: v.z,
                    });
                }
                Some(v)
            }
            FrameSource::GpsOrigin => None,
        };
        Ok(Self {
            source,
            projection,
            fleet_origin,
            origin: None,
            offset,
        })
    }

    /// Takes the integer fields of a `GPS_GLOBAL_ORIGIN` (latitude and
    /// longitude in 1e-7 degrees, altitude in millimetres AMSL).
    pub fn handle_gps_origin(&mut self, lat_e7: i32, lon_e7: i32, alt_mm: i32) -> OriginUpdate {
        let raw = (lat_e7, lon_e7, alt_mm);
        if let Some((last, _)) = self.origin {
            if last == raw {
                return OriginUpdate::Unchanged;
            }
        }
        let point = match GeoPoint::from_mavlink(lat_e7, lon_e7, alt_mm) {
            Ok(p) => p,
            Err(e) => return OriginUpdate::Rejected(OriginRejection::Invalid(e)),
        };
        let offset = self.projection.project(&self.fleet_origin, &point);
        let horizontal = offset.x.hypot(offset.y);
        if !horizontal.is_finite() || horizontal > MAX_ORIGIN_DISTANCE_M {
            return OriginUpdate::Rejected(OriginRejection::TooFar(horizontal));
        }
        let previous = self.origin.replace((raw, point));
        match self.source {
            FrameSource::Configured(_) => OriginUpdate::Recorded { origin: point },
            FrameSource::GpsOrigin => {
                let old_offset = self.offset.replace(offset);
                match (previous, old_offset) {
                    (Some((_, old_origin)), Some(old_offset)) => OriginUpdate::Changed {
                        old_origin,
                        new_origin: point,
                        old_offset,
                        new_offset: offset,
                    },
                    _ => OriginUpdate::Initial {
                        origin: point,
                        offset,
                    },
                }
            }
        }
    }

    /// The vehicle's position in the fleet frame (NED metres) from its
    /// `LOCAL_POSITION_NED` (NED metres from its estimator origin). `None`
    /// until the offset is known, or if `local` is not finite.
    pub fn to_fleet(&self, local: &Vector3<f64>) -> Option<Vector3<f64>> {
        let out = local + self.offset?;
        (out.x.is_finite() && out.y.is_finite() && out.z.is_finite()).then_some(out)
    }

    /// The inverse of [`VehicleFrame::to_fleet`]: a fleet-frame position
    /// (NED metres) in the vehicle's local frame.
    pub fn to_local(&self, fleet: &Vector3<f64>) -> Option<Vector3<f64>> {
        let out = fleet - self.offset?;
        (out.x.is_finite() && out.y.is_finite() && out.z.is_finite()).then_some(out)
    }

    /// The offset (position of the vehicle's origin in the fleet frame, NED
    /// metres), once known.
    pub fn offset(&self) -> Option<Vector3<f64>> {
        self.offset
    }

    /// The last accepted `GPS_GLOBAL_ORIGIN`, if any.
    pub fn origin(&self) -> Option<GeoPoint> {
        self.origin.map(|(_, p)| p)
    }

    /// The projection of this vehicle's autopilot.
    pub fn projection(&self) -> Projection {
        self.projection
    }

    /// Where the offset comes from.
    pub fn source(&self) -> FrameSource {
        self.source
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn gp(lat: f64, lon: f64, alt: f64) -> GeoPoint {
        GeoPoint::new(lat, lon, alt).unwrap()
    }

    #[test]
    fn wrap_keeps_range() {
        assert_eq!(wrap_deg_180(190.0), -170.0);
        assert_eq!(wrap_deg_180(-190.0), 170.0);
        assert_eq!(wrap_deg_180(180.0), -180.0);
        assert_eq!(wrap_deg_180(0.0), 0.0);
        assert!(wrap_deg_180(-1e-300) < 180.0);
    }

    #[test]
    fn from_mavlink_scales_and_checks() {
        let p = GeoPoint::from_mavlink(473_977_420, 85_455_940, 488_000).unwrap();
        assert!((p.lat_deg - 47.397742).abs() < 1e-12);
        assert!((p.lon_deg - 8.545594).abs() < 1e-12);
        assert!((p.alt_m - 488.0).abs() < 1e-12);
        assert!(matches!(
            GeoPoint::from_mavlink(900_000_001, 0, 0),
            Err(FrameError::LatitudeOutOfRange(_))
        ));
        assert!(matches!(
            GeoPoint::from_mavlink(0, -1_800_000_001, 0),
            Err(FrameError::LongitudeOutOfRange(_))
        ));
        assert!(matches!(
            GeoPoint::new(f64::NAN, 0.0, 0.0),
            Err(FrameError::NonFinite { .. })
        ));
    }

    #[test]
    fn origin_projects_to_zero_in_both() {
        let o = gp(-33.8688, 151.2093, 20.0);
        for proj in [Projection::Px4, Projection::ArduPilot] {
            assert_eq!(proj.project(&o, &o), Vector3::zeros());
            assert_eq!(proj.unproject(&o, &Vector3::zeros()), o);
        }
    }

    #[test]
    fn antipode_and_poles_stay_finite() {
        let o = gp(0.0, 0.0, 0.0);
        for p in [
            gp(0.0, 180.0, 0.0),
            gp(90.0, 0.0, 0.0),
            gp(-90.0, 45.0, 0.0),
        ] {
            for proj in [Projection::Px4, Projection::ArduPilot] {
                let v = proj.project(&o, &p);
                assert!(v.iter().all(|x| x.is_finite()), "{proj:?} {p:?} {v}");
            }
        }
        // Half the circumference on PX4's sphere.
        let v = Projection::Px4.project(&o, &gp(0.0, 180.0, 0.0));
        assert!(
            (v.norm() - std::f64::consts::PI * PX4_EARTH_RADIUS_M).abs() < 1.0,
            "{v}"
        );
    }

    #[test]
    fn down_is_minus_altitude_difference() {
        let o = gp(10.0, 20.0, 100.0);
        let p = gp(10.0, 20.0, 130.5);
        for proj in [Projection::Px4, Projection::ArduPilot] {
            assert_eq!(proj.project(&o, &p).z, -30.5);
        }
    }

    #[test]
    fn gps_source_unknown_until_origin_then_initial_unchanged_changed() {
        let fleet = gp(47.0, 8.0, 400.0);
        let mut f = VehicleFrame::new(FrameSource::GpsOrigin, Projection::Px4, fleet).unwrap();
        assert_eq!(f.to_fleet(&Vector3::new(1.0, 2.0, 3.0)), None);
        let first = f.handle_gps_origin(470_000_000, 80_000_000, 410_000);
        let OriginUpdate::Initial { offset, .. } = first else {
            panic!("expected Initial, got {first:?}")
        };
        assert_eq!(offset, Vector3::new(0.0, 0.0, -10.0));
        assert_eq!(
            f.to_fleet(&Vector3::new(1.0, 2.0, 3.0)),
            Some(Vector3::new(1.0, 2.0, -7.0))
        );
        assert_eq!(
            f.handle_gps_origin(470_000_000, 80_000_000, 410_000),
            OriginUpdate::Unchanged
        );
        // 1e-5 degree north, about 1.11 m.
        let ch = f.handle_gps_origin(470_000_100, 80_000_000, 410_000);
        let OriginUpdate::Changed {
            old_offset,
            new_offset,
            ..
        } = ch
        else {
            panic!("expected Changed, got {ch:?}")
        };
        assert_eq!(old_offset, offset);
        assert!((new_offset.x - 1.111_949).abs() < 1e-5, "{new_offset}");
        assert_eq!(f.offset(), Some(new_offset));
        let back = f.to_local(&f.to_fleet(&Vector3::new(5.0, 6.0, 7.0)).unwrap());
        assert!((back.unwrap() - Vector3::new(5.0, 6.0, 7.0)).norm() < 1e-12);
    }

    #[test]
    fn rejected_origins_keep_state() {
        let fleet = gp(47.0, 8.0, 400.0);
        let mut f =
            VehicleFrame::new(FrameSource::GpsOrigin, Projection::ArduPilot, fleet).unwrap();
        // Null Island: an unset origin, thousands of km away.
        assert!(matches!(
            f.handle_gps_origin(0, 0, 0),
            OriginUpdate::Rejected(OriginRejection::TooFar(_))
        ));
        assert!(matches!(
            f.handle_gps_origin(i32::MAX, 0, 0),
            OriginUpdate::Rejected(OriginRejection::Invalid(_))
        ));
        assert_eq!(f.offset(), None);
        assert!(matches!(
            f.handle_gps_origin(470_000_000, 80_000_000, 400_000),
            OriginUpdate::Initial { .. }
        ));
        assert!(matches!(
            f.handle_gps_origin(0, 0, 0),
            OriginUpdate::Rejected(_)
        ));
        assert_eq!(f.offset(), Some(Vector3::zeros()));
    }

    #[test]
    fn configured_source_ignores_origin_for_offset() {
        let fleet = gp(47.0, 8.0, 400.0);
        let off = Vector3::new(5.0, -3.0, 0.0);
        let mut f =
            VehicleFrame::new(FrameSource::Configured(off), Projection::Px4, fleet).unwrap();
        assert_eq!(f.to_fleet(&Vector3::zeros()), Some(off));
        assert!(matches!(
            f.handle_gps_origin(470_010_000, 80_000_000, 400_000),
            OriginUpdate::Recorded { .. }
        ));
        assert_eq!(f.offset(), Some(off));
        assert!(f.origin().is_some());
        assert!(VehicleFrame::new(
            FrameSource::Configured(Vector3::new(f64::NAN, 0.0, 0.0)),
            Projection::Px4,
            fleet
        )
        .is_err());
    }

    #[test]
    fn to_fleet_refuses_non_finite_local() {
        let fleet = gp(47.0, 8.0, 400.0);
        let f = VehicleFrame::new(
            FrameSource::Configured(Vector3::zeros()),
            Projection::Px4,
            fleet,
        )
        .unwrap();
        assert_eq!(f.to_fleet(&Vector3::new(f64::NAN, 0.0, 0.0)), None);
        assert_eq!(f.to_fleet(&Vector3::new(0.0, f64::INFINITY, 0.0)), None);
    }
}
