//! The geofence: a polygon or a cylinder in the fleet frame, with an
//! altitude floor and ceiling, and the distances to its boundary.
//!
//! Horizontal coordinates are fleet-frame north/east metres; altitudes are
//! up-positive metres above the fleet origin (`alt = -down`), as in the
//! configuration (SPEC section 0). **Signed distances are positive inside
//! the fence and negative outside**; normals are unit vectors pointing
//! **outward** (from the vehicle towards the nearest boundary point when it
//! is inside, away from the fence when it is outside).

use thiserror::Error;

use crate::field::Vec3;
use crate::frame::GeoPoint;

/// Below this a length is treated as zero (a point on the boundary).
const EPS: f64 = 1e-9;
/// Smallest polygon area accepted, m².
const MIN_AREA: f64 = 1e-3;

/// Why a fence was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FenceError {
    /// A polygon needs at least three distinct corners.
    #[error("a polygon fence needs at least 3 distinct points, got {0}")]
    TooFewPoints(usize),
    /// A coordinate or parameter is NaN or infinite.
    #[error("{what} is not a finite number ({value})")]
    NonFinite {
        /// Which value.
        what: String,
        /// The value as given.
        value: f64,
    },
    /// Two consecutive corners coincide.
    #[error("polygon points {0} and {1} are the same point")]
    DuplicatePoint(usize, usize),
    /// The polygon encloses (almost) no area.
    #[error("the polygon encloses no area ({0:.6} m²)")]
    NoArea(f64),
    /// Two edges that do not share a corner cross or touch.
    #[error("the polygon crosses itself: edges {0} and {1} intersect")]
    SelfIntersecting(usize, usize),
    /// A cylinder radius that is not positive.
    #[error("cylinder radius {0} m: must be > 0")]
    BadRadius(f64),
    /// The ceiling is not above the floor.
    #[error("ceiling_alt {ceiling} m must be above floor_alt {floor} m")]
    FloorAboveCeiling {
        /// Floor, metres up-positive.
        floor: f64,
        /// Ceiling, metres up-positive.
        ceiling: f64,
    },
    /// A margin or speed out of range.
    #[error("{what} = {value}: {reason}")]
    BadMargin {
        /// Which value.
        what: &'static str,
        /// The value as given.
        value: f64,
        /// Why it is refused.
        reason: &'static str,
    },
    /// A latitude/longitude corner was refused.
    #[error("polygon point {index}: {source}")]
    Geo {
        /// Index of the point.
        index: usize,
        /// Why.
        source: crate::frame::FrameError,
    },
}

/// The horizontal shape of a fence, fleet frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub enum FenceShape {
    /// A simple polygon (no self-crossing, convex or not) of `(north, east)`
    /// corners, in either winding; the closing edge from the last corner
    /// back to the first is implied (a repeated first corner at the end is
    /// dropped).
    Polygon(Vec<(f64, f64)>),
    /// A vertical cylinder.
    Cylinder {
        /// Centre, north metres.
        n: f64,
        /// Centre, east metres.
        e: f64,
        /// Radius, metres (> 0).
        radius: f64,
    },
}

impl FenceShape {
    /// A polygon from latitude/longitude corners (degrees), each projected
    /// into the fleet frame around `origin` with `project` (for example
    /// `|o, p| Projection::Px4.project(o, p)`, from `crate::frame`). Only
    /// the north and east parts of the projection are used.
    pub fn polygon_from_geo(
        origin: &GeoPoint,
        points: &[(f64, f64)],
        project: impl Fn(&GeoPoint, &GeoPoint) -> Vec3,
    ) -> Result<FenceShape, FenceError> {
        origin
            .validate()
            .map_err(|source| FenceError::Geo { index: 0, source })?;
        let mut out = Vec::with_capacity(points.len());
        for (index, &(lat, lon)) in points.iter().enumerate() {
            let p = GeoPoint::new(lat, lon, origin.alt_m)
                .map_err(|source| FenceError::Geo { index, source })?;
            let ned = project(origin, &p);
            out.push((ned.x, ned.y));
        }
        Ok(FenceShape::Polygon(out))
    }
}

/// How the fence treats a vehicle outside it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margins {
    /// Outside by more than this (metres), the vehicle is commanded back in.
    pub soft: f64,
    /// Outside by more than this (metres, >= `soft`), it is a breach.
    pub hard: f64,
    /// The inward speed of the way back, m/s (> 0).
    pub return_speed: f64,
}

/// Default soft margin, metres.
pub const DEFAULT_SOFT_MARGIN: f64 = 1.0;
/// Default hard margin, metres.
pub const DEFAULT_HARD_MARGIN: f64 = 5.0;
/// Default return speed, m/s.
pub const DEFAULT_RETURN_SPEED: f64 = 1.0;

impl Default for Margins {
    fn default() -> Self {
        Margins {
            soft: DEFAULT_SOFT_MARGIN,
            hard: DEFAULT_HARD_MARGIN,
            return_speed: DEFAULT_RETURN_SPEED,
        }
    }
}

/// The nearest part of the boundary, seen from one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Boundary {
    /// Signed distance, metres: positive inside, negative outside.
    pub distance: f64,
    /// Outward unit normal (fleet frame NED; horizontal for walls, `+down`
    /// for the floor, `-down` for the ceiling).
    pub normal: Vec3,
}

#[derive(Debug, Clone, PartialEq)]
enum Horizontal {
    /// Corners wound counter-clockwise in the (north, east) plane.
    Polygon(Vec<[f64; 2]>),
    Cylinder {
        c: [f64; 2],
        radius: f64,
    },
}

/// A validated geofence (see the module docs for frames and signs).
#[derive(Debug, Clone, PartialEq)]
pub struct Fence {
    horizontal: Horizontal,
    floor_alt: f64,
    ceiling_alt: f64,
    margins: Margins,
}

fn finite(what: &str, value: f64) -> Result<(), FenceError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(FenceError::NonFinite {
            what: what.to_string(),
            value,
        })
    }
}

fn signed_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let a = p[i];
            let b = p[(i + 1) % n];
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        * 0.5
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn on_segment(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> bool {
    p[0] >= a[0].min(b[0])
        && p[0] <= a[0].max(b[0])
        && p[1] >= a[1].min(b[1])
        && p[1] <= a[1].max(b[1])
}

/// Whether segments ab and cd intersect or touch.
fn segments_meet(a: [f64; 2], b: [f64; 2], c: [f64; 2], d: [f64; 2]) -> bool {
    let d1 = cross(c, d, a);
    let d2 = cross(c, d, b);
    let d3 = cross(a, b, c);
    let d4 = cross(a, b, d);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && on_segment(c, d, a))
        || (d2 == 0.0 && on_segment(c, d, b))
        || (d3 == 0.0 && on_segment(a, b, c))
        || (d4 == 0.0 && on_segment(a, b, d))
}

/// The point of segment ab nearest to p.
fn nearest_on_segment(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> [f64; 2] {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [a[0] + t * d[0], a[1] + t * d[1]]
}

/// Outward unit normal of edge ab of a counter-clockwise polygon.
fn edge_normal(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len = d[0].hypot(d[1]);
    [d[1] / len, -d[0] / len]
}

/// Even-odd point-in-polygon test.
fn contains(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = poly.len();
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

/// One wall of the fence as seen from a point inside it: the distance to
/// the nearest point of one edge (or the cylinder wall) and the unit vector
/// towards it. Used by the velocity filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Wall {
    pub distance: f64,
    pub normal: [f64; 2],
}

impl Fence {
    /// A fence from its horizontal shape, altitude floor and ceiling
    /// (metres above the fleet origin, up-positive; use `f64::INFINITY`
    /// for no ceiling and `f64::NEG_INFINITY` for no floor) and margins.
    pub fn new(
        shape: FenceShape,
        floor_alt: f64,
        ceiling_alt: f64,
        margins: Margins,
    ) -> Result<Fence, FenceError> {
        if floor_alt.is_nan() || floor_alt == f64::INFINITY {
            return Err(FenceError::NonFinite {
                what: "floor_alt".into(),
                value: floor_alt,
            });
        }
        if ceiling_alt.is_nan() || ceiling_alt == f64::NEG_INFINITY {
            return Err(FenceError::NonFinite {
                what: "ceiling_alt".into(),
                value: ceiling_alt,
            });
        }
        if ceiling_alt <= floor_alt {
            return Err(FenceError::FloorAboveCeiling {
                floor: floor_alt,
                ceiling: ceiling_alt,
            });
        }
        if !(margins.soft.is_finite() && margins.soft >= 0.0) {
            return Err(FenceError::BadMargin {
                what: "soft_margin",
                value: margins.soft,
                reason: "must be a finite number >= 0",
            });
        }
        if !(margins.hard.is_finite() && margins.hard >= margins.soft) {
            return Err(FenceError::BadMargin {
                what: "hard_margin",
                value: margins.hard,
                reason: "must be a finite number >= soft_margin",
            });
        }
        if !(margins.return_speed.is_finite() && margins.return_speed > 0.0) {
            return Err(FenceError::BadMargin {
                what: "return_speed",
                value: margins.return_speed,
                reason: "must be a finite number > 0",
            });
        }
        let horizontal = match shape {
            FenceShape::Cylinder { n, e, radius } => {
                finite("cylinder centre n", n)?;
                finite("cylinder centre e", e)?;
                if !(radius.is_finite() && radius > 0.0) {
                    return Err(FenceError::BadRadius(radius));
                }
                Horizontal::Cylinder { c: [n, e], radius }
            }
            FenceShape::Polygon(points) => Horizontal::Polygon(validate_polygon(&points)?),
        };
        Ok(Fence {
            horizontal,
            floor_alt,
            ceiling_alt,
            margins,
        })
    }

    /// The margins.
    pub fn margins(&self) -> Margins {
        self.margins
    }

    /// Floor, metres above the fleet origin (up-positive).
    pub fn floor_alt(&self) -> f64 {
        self.floor_alt
    }

    /// Ceiling, metres above the fleet origin (up-positive).
    pub fn ceiling_alt(&self) -> f64 {
        self.ceiling_alt
    }

    /// The polygon's corners `(north, east)`, counter-clockwise in the
    /// (north, east) plane, or `None` for a cylinder.
    pub fn polygon(&self) -> Option<Vec<(f64, f64)>> {
        match &self.horizontal {
            Horizontal::Polygon(p) => Some(p.iter().map(|c| (c[0], c[1])).collect()),
            Horizontal::Cylinder { .. } => None,
        }
    }

    /// The nearest wall (horizontal only) from `(north, east)`: signed
    /// distance (positive inside) and outward normal. `None` for a
    /// non-finite point.
    pub fn horizontal(&self, n: f64, e: f64) -> Option<Boundary> {
        if !(n.is_finite() && e.is_finite()) {
            return None;
        }
        let p = [n, e];
        let (distance, normal) = match &self.horizontal {
            Horizontal::Cylinder { c, radius } => {
                let d = [p[0] - c[0], p[1] - c[1]];
                let r = d[0].hypot(d[1]);
                let normal = if r > EPS {
                    [d[0] / r, d[1] / r]
                } else {
                    [1.0, 0.0]
                };
                (radius - r, normal)
            }
            Horizontal::Polygon(poly) => {
                let (dmin, q, edge) = nearest_edge(poly, p);
                let inside = contains(poly, p);
                let k = poly.len();
                let normal = if dmin > EPS {
                    let s = if inside { 1.0 } else { -1.0 };
                    [s * (q[0] - p[0]) / dmin, s * (q[1] - p[1]) / dmin]
                } else {
                    edge_normal(poly[edge], poly[(edge + 1) % k])
                };
                (if inside { dmin } else { -dmin }, normal)
            }
        };
        Some(Boundary {
            distance,
            normal: Vec3::new(normal[0], normal[1], 0.0),
        })
    }

    /// The nearest part of the whole boundary (walls, floor, ceiling) from
    /// a fleet-frame NED position. `None` for a non-finite position.
    pub fn nearest(&self, pos: &Vec3) -> Option<Boundary> {
        if !pos.iter().all(|x| x.is_finite()) {
            return None;
        }
        let mut best = self.horizontal(pos.x, pos.y)?;
        let alt = -pos.z;
        let floor = Boundary {
            distance: alt - self.floor_alt,
            normal: Vec3::new(0.0, 0.0, 1.0),
        };
        let ceiling = Boundary {
            distance: self.ceiling_alt - alt,
            normal: Vec3::new(0.0, 0.0, -1.0),
        };
        for b in [floor, ceiling] {
            if b.distance < best.distance {
                best = b;
            }
        }
        Some(best)
    }

    /// Signed distance to the whole boundary, metres: positive inside,
    /// negative outside (NaN for a non-finite position).
    pub fn signed_distance(&self, pos: &Vec3) -> f64 {
        self.nearest(pos).map_or(f64::NAN, |b| b.distance)
    }

    /// Whether a fleet-frame position is inside (on the boundary counts).
    pub fn contains(&self, pos: &Vec3) -> bool {
        self.signed_distance(pos) >= 0.0
    }

    /// Every wall within `reach` metres of a point inside the fence: for a
    /// polygon one per edge (the nearest point of that edge, so a corner
    /// gives a radial wall), for a cylinder its nearest wall. At the centre
    /// of a cylinder every direction is a wall at `radius`: `None` there
    /// means "cap the horizontal speed instead".
    pub(crate) fn walls_within(&self, n: f64, e: f64, reach: f64, out: &mut Vec<Wall>) -> bool {
        out.clear();
        let p = [n, e];
        match &self.horizontal {
            Horizontal::Cylinder { c, radius } => {
                let d = [p[0] - c[0], p[1] - c[1]];
                let r = d[0].hypot(d[1]);
                if r <= EPS {
                    return false;
                }
                let distance = radius - r;
                if distance < reach {
                    out.push(Wall {
                        distance,
                        normal: [d[0] / r, d[1] / r],
                    });
                }
            }
            Horizontal::Polygon(poly) => {
                let k = poly.len();
                for i in 0..k {
                    let (a, b) = (poly[i], poly[(i + 1) % k]);
                    let q = nearest_on_segment(a, b, p);
                    let v = [q[0] - p[0], q[1] - p[1]];
                    let distance = v[0].hypot(v[1]);
                    if distance >= reach {
                        continue;
                    }
                    let normal = if distance > EPS {
                        [v[0] / distance, v[1] / distance]
                    } else {
                        edge_normal(a, b)
                    };
                    out.push(Wall { distance, normal });
                }
            }
        }
        true
    }

    /// Cylinder radius (for the speed cap at its centre), if a cylinder.
    pub(crate) fn radius(&self) -> Option<f64> {
        match &self.horizontal {
            Horizontal::Cylinder { radius, .. } => Some(*radius),
            Horizontal::Polygon(_) => None,
        }
    }
}

/// The nearest edge of a polygon: distance, nearest point, edge index.
fn nearest_edge(poly: &[[f64; 2]], p: [f64; 2]) -> (f64, [f64; 2], usize) {
    let k = poly.len();
    let mut best = (f64::INFINITY, poly[0], 0);
    for i in 0..k {
        let q = nearest_on_segment(poly[i], poly[(i + 1) % k], p);
        let d = (q[0] - p[0]).hypot(q[1] - p[1]);
        if d < best.0 {
            best = (d, q, i);
        }
    }
    best
}

fn validate_polygon(points: &[(f64, f64)]) -> Result<Vec<[f64; 2]>, FenceError> {
    let mut pts: Vec<[f64; 2]> = Vec::with_capacity(points.len());
    for (i, &(n, e)) in points.iter().enumerate() {
        finite(&format!("polygon point {i} n"), n)?;
        finite(&format!("polygon point {i} e"), e)?;
        pts.push([n, e]);
    }
    if pts.len() >= 2 && pts.first() == pts.last() {
        pts.pop();
    }
    if pts.len() < 3 {
        return Err(FenceError::TooFewPoints(pts.len()));
    }
    let k = pts.len();
    for i in 0..k {
        let j = (i + 1) % k;
        if pts[i] == pts[j] {
            return Err(FenceError::DuplicatePoint(i, j));
        }
    }
    for i in 0..k {
        for j in i + 1..k {
            // Adjacent edges share a corner; they may only meet there.
            let adjacent = j == i + 1 || (i == 0 && j == k - 1);
            if adjacent {
                continue;
            }
            if segments_meet(pts[i], pts[(i + 1) % k], pts[j], pts[(j + 1) % k]) {
                return Err(FenceError::SelfIntersecting(i, j));
            }
        }
    }
    // An edge folding back onto its neighbour (a spike) is a crossing too.
    for i in 0..k {
        let a = pts[(i + k - 1) % k];
        let b = pts[i];
        let c = pts[(i + 1) % k];
        if cross(b, a, c) == 0.0 {
            let d1 = [a[0] - b[0], a[1] - b[1]];
            let d2 = [c[0] - b[0], c[1] - b[1]];
            if d1[0] * d2[0] + d1[1] * d2[1] > 0.0 {
                return Err(FenceError::SelfIntersecting((i + k - 1) % k, i));
            }
        }
    }
    let area = signed_area(&pts);
    if area.abs() < MIN_AREA {
        return Err(FenceError::NoArea(area.abs()));
    }
    if area < 0.0 {
        pts.reverse();
    }
    Ok(pts)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn square() -> Fence {
        Fence::new(
            FenceShape::Polygon(vec![(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]),
            0.0,
            20.0,
            Margins::default(),
        )
        .unwrap()
    }

    #[test]
    fn polygon_signed_distance_and_normal() {
        let f = square();
        let b = f.horizontal(2.0, 5.0).unwrap();
        assert!((b.distance - 2.0).abs() < 1e-12);
        assert!((b.normal - Vec3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        // Outside, beyond the east wall: negative, normal still outward.
        let b = f.horizontal(5.0, 13.0).unwrap();
        assert!((b.distance + 3.0).abs() < 1e-12);
        assert!((b.normal - Vec3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        // Outside past a corner: distance to the corner, radial normal.
        let b = f.horizontal(13.0, 14.0).unwrap();
        assert!((b.distance + 5.0).abs() < 1e-12);
        assert!((b.normal - Vec3::new(0.6, 0.8, 0.0)).norm() < 1e-12);
        // On the boundary: zero, the edge's outward normal.
        let b = f.horizontal(10.0, 5.0).unwrap();
        assert_eq!(b.distance, 0.0);
        assert!((b.normal - Vec3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn winding_does_not_matter() {
        let cw = Fence::new(
            FenceShape::Polygon(vec![
                (0.0, 0.0),
                (10.0, 0.0),
                (10.0, 10.0),
                (0.0, 10.0),
                (0.0, 0.0),
            ]),
            0.0,
            20.0,
            Margins::default(),
        )
        .unwrap();
        let ccw = square();
        for p in [(1.0, 2.0), (10.0, 3.0), (-4.0, 11.0)] {
            assert_eq!(cw.horizontal(p.0, p.1), ccw.horizontal(p.0, p.1));
        }
    }

    #[test]
    fn concave_polygon_inside_test() {
        // An L: the notch at (5..10, 5..10) is outside.
        let f = Fence::new(
            FenceShape::Polygon(vec![
                (0.0, 0.0),
                (10.0, 0.0),
                (10.0, 5.0),
                (5.0, 5.0),
                (5.0, 10.0),
                (0.0, 10.0),
            ]),
            0.0,
            20.0,
            Margins::default(),
        )
        .unwrap();
        assert!(f.horizontal(2.0, 8.0).unwrap().distance > 0.0);
        let b = f.horizontal(8.0, 8.0).unwrap();
        assert!((b.distance + 3.0).abs() < 1e-12);
    }

    #[test]
    fn vertical_distances_use_up_positive_alt() {
        let f = square();
        // 3 m up (down = -3): floor at 0 is 3 m below.
        let b = f.nearest(&Vec3::new(5.0, 5.0, -3.0)).unwrap();
        assert!((b.distance - 3.0).abs() < 1e-12);
        assert_eq!(b.normal, Vec3::new(0.0, 0.0, 1.0));
        let b = f.nearest(&Vec3::new(5.0, 5.0, -19.0)).unwrap();
        assert!((b.distance - 1.0).abs() < 1e-12);
        assert_eq!(b.normal, Vec3::new(0.0, 0.0, -1.0));
        assert!(f.signed_distance(&Vec3::new(5.0, 5.0, -25.0)) < 0.0);
        assert!(f.signed_distance(&Vec3::new(f64::NAN, 5.0, -5.0)).is_nan());
    }

    #[test]
    fn cylinder_distance() {
        let f = Fence::new(
            FenceShape::Cylinder {
                n: 10.0,
                e: -10.0,
                radius: 5.0,
            },
            f64::NEG_INFINITY,
            f64::INFINITY,
            Margins::default(),
        )
        .unwrap();
        let b = f.horizontal(13.0, -6.0).unwrap();
        assert!(b.distance.abs() < 1e-12);
        assert!((b.normal - Vec3::new(0.6, 0.8, 0.0)).norm() < 1e-12);
        assert!((f.horizontal(10.0, -10.0).unwrap().distance - 5.0).abs() < 1e-12);
        // No floor or ceiling: only the wall counts.
        assert!((f.signed_distance(&Vec3::new(10.0, -10.0, 1e6)) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn bad_fences_are_refused() {
        let m = Margins::default();
        let poly = |p: Vec<(f64, f64)>| Fence::new(FenceShape::Polygon(p), 0.0, 10.0, m);
        assert_eq!(
            poly(vec![(0.0, 0.0), (1.0, 0.0)]),
            Err(FenceError::TooFewPoints(2))
        );
        assert!(matches!(
            poly(vec![(0.0, 0.0), (10.0, 10.0), (10.0, 0.0), (0.0, 10.0)]),
            Err(FenceError::SelfIntersecting(..))
        ));
        assert!(matches!(
            poly(vec![(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)]),
            Err(FenceError::SelfIntersecting(..)) | Err(FenceError::NoArea(_))
        ));
        assert!(matches!(
            poly(vec![(0.0, 0.0), (0.0, 0.0), (2.0, 2.0), (0.0, 2.0)]),
            Err(FenceError::DuplicatePoint(0, 1))
        ));
        assert!(matches!(
            poly(vec![(0.0, f64::NAN), (1.0, 0.0), (0.0, 1.0)]),
            Err(FenceError::NonFinite { .. })
        ));
        let cyl = FenceShape::Cylinder {
            n: 0.0,
            e: 0.0,
            radius: 0.0,
        };
        assert_eq!(
            Fence::new(cyl.clone(), 0.0, 10.0, m),
            Err(FenceError::BadRadius(0.0))
        );
        let cyl = FenceShape::Cylinder {
            n: 0.0,
            e: 0.0,
            radius: 3.0,
        };
        assert!(matches!(
            Fence::new(cyl.clone(), 10.0, 10.0, m),
            Err(FenceError::FloorAboveCeiling { .. })
        ));
        let bad = Margins {
            soft: 3.0,
            hard: 2.0,
            return_speed: 1.0,
        };
        assert!(matches!(
            Fence::new(cyl.clone(), 0.0, 10.0, bad),
            Err(FenceError::BadMargin {
                what: "hard_margin",
                ..
            })
        ));
        let bad = Margins {
            return_speed: 0.0,
            ..m
        };
        assert!(matches!(
            Fence::new(cyl, 0.0, 10.0, bad),
            Err(FenceError::BadMargin {
                what: "return_speed",
                ..
            })
        ));
    }

    #[test]
    fn polygon_from_latitude_longitude() {
        use crate::frame::Projection;
        let origin = GeoPoint::new(47.397742, 8.545594, 488.0).unwrap();
        let shape = FenceShape::polygon_from_geo(
            &origin,
            &[
                (47.397742, 8.545594),
                (47.398742, 8.545594),
                (47.398742, 8.546594),
            ],
            |o, p| Projection::Px4.project(o, p),
        )
        .unwrap();
        let FenceShape::Polygon(p) = &shape else {
            panic!("not a polygon")
        };
        assert_eq!(p.len(), 3);
        assert!(p[0].0.abs() < 1e-9 && p[0].1.abs() < 1e-9);
        // 0.001 degree of latitude is about 111 m north.
        assert!((p[1].0 - 111.19).abs() < 0.05, "{:?}", p[1]);
        assert!(p[1].1.abs() < 1e-6);
        assert!(p[2].1 > 70.0 && p[2].1 < 80.0);
        assert!(Fence::new(shape, 0.0, 50.0, Margins::default()).is_ok());
        assert!(matches!(
            FenceShape::polygon_from_geo(&origin, &[(95.0, 0.0)], |o, p| Projection::Px4
                .project(o, p)),
            Err(FenceError::Geo { index: 0, .. })
        ));
    }
}
