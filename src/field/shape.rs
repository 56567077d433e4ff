//! The band's geometry: weighted distance, band direction, limiting
//! functions, surface area and team capacity (SPEC 1.1 to 1.3, 1.5, 1.6).

use super::{first_free_axis, Axis, Vec3, EPS_LEN};

/// Exponent of Knud Thomsen's surface-area approximation (SPEC 1.6).
const THOMSEN_P: f64 = 1.6;

/// The ellipsoidal band around the centre. Lengths in metres (or thesis units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// Semi-axis along north, R*.
    pub r_star: f64,
    /// North semi-axis / east semi-axis.
    pub gamma: f64,
    /// North semi-axis / down semi-axis.
    pub lambda: f64,
    /// Half-width of the band inside R*.
    pub dr_in: f64,
    /// Half-width of the band outside R*.
    pub dr_out: f64,
}

/// What the three semi-axes make.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShapeKind {
    /// All three semi-axes equal.
    Sphere,
    /// Two equal semi-axes, the third longer.
    Prolate,
    /// Two equal semi-axes, the third shorter.
    Oblate,
    /// Three different semi-axes.
    Triaxial,
}

impl ShapeKind {
    /// A word for people.
    pub fn describe(self) -> &'static str {
        match self {
            ShapeKind::Sphere => "sphere",
            ShapeKind::Prolate => "prolate spheroid",
            ShapeKind::Oblate => "oblate spheroid",
            ShapeKind::Triaxial => "triaxial ellipsoid",
        }
    }
}

impl Shape {
    /// Semi-axes (north, east, down) of the surface `r = r_star`.
    pub fn semi_axes(&self) -> [f64; 3] {
        [
            self.r_star,
            self.r_star / self.gamma,
            self.r_star / self.lambda,
        ]
    }

    /// The inner surface's level, `r_star - dr_in`.
    pub fn r_in(&self) -> f64 {
        self.r_star - self.dr_in
    }

    /// The outer surface's level, `r_star + dr_out`.
    pub fn r_out(&self) -> f64 {
        self.r_star + self.dr_out
    }

    /// Tolerance of "in the band" (SPEC section 0): `0.01 r_star`.
    pub fn tol(&self) -> f64 {
        0.01 * self.r_star
    }

    /// Classify the semi-axes (relative tolerance 1e-9).
    pub fn kind(&self) -> ShapeKind {
        let [a, b, c] = self.semi_axes();
        let eq = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(y.abs());
        match (eq(a, b), eq(a, c), eq(b, c)) {
            (true, true, _) => ShapeKind::Sphere,
            (true, false, _) => pair_kind(a, c),
            (false, true, _) => pair_kind(a, b),
            (false, false, true) => pair_kind(b, a),
            _ => ShapeKind::Triaxial,
        }
    }

    /// Weighted distance (3.9): `sqrt(dn^2 + gamma^2 de^2 + lambda^2 dd^2)`, with `d = p - c`.
    pub fn weighted_distance(&self, d: &Vec3) -> f64 {
        let g2 = self.gamma * self.gamma;
        let l2 = self.lambda * self.lambda;
        (d.x * d.x + g2 * d.y * d.y + l2 * d.z * d.z).sqrt()
    }

    /// Band direction (3.8): the unit steepest-ascent direction of `r` at
    /// `d = p - c`, away from the centre. At the centre (`|g| < 1e-9`), the
    /// first axis that is not held.
    pub fn band_direction(&self, d: &Vec3, held: Option<Axis>) -> Vec3 {
        let g = Vec3::new(
            d.x,
            self.gamma * self.gamma * d.y,
            self.lambda * self.lambda * d.z,
        );
        let n = g.norm();
        if n < EPS_LEN || !n.is_finite() {
            first_free_axis(held)
        } else {
            g / n
        }
    }

    /// `S_minus` (3.12): how far beyond the outer surface, in units of r_star.
    pub fn s_minus(&self, r: f64) -> f64 {
        let r_out = self.r_out();
        if r > r_out {
            (r - r_out) / self.r_star
        } else {
            0.0
        }
    }

    /// `S_plus` (3.13): how far inside the inner surface, in units of r_star.
    pub fn s_plus(&self, r: f64) -> f64 {
        let r_in = self.r_in();
        if r < r_in {
            (r_in - r) / self.r_star
        } else {
            0.0
        }
    }

    /// `W = S_plus - S_minus` (3.15): zero in the band, positive inside, negative outside.
    pub fn w(&self, r: f64) -> f64 {
        self.s_plus(r) - self.s_minus(r)
    }

    /// In the band with tolerance: `r_in - tol <= r <= r_out + tol` (SPEC section 0).
    pub fn in_band(&self, r: f64) -> bool {
        let tol = self.tol();
        r >= self.r_in() - tol && r <= self.r_out() + tol
    }

    /// In the strict band `r_in <= r <= r_out`.
    pub fn in_strict_band(&self, r: f64) -> bool {
        r >= self.r_in() && r <= self.r_out()
    }

    /// How far outside the strict band a weighted distance lies (0 inside it).
    pub fn excursion(&self, r: f64) -> f64 {
        (self.r_in() - r).max(r - self.r_out()).max(0.0)
    }

    /// Knud Thomsen's `T` for the surface `r = r_star` (SPEC 1.6): the
    /// surface area is `4 pi T`.
    pub fn thomsen_t(&self) -> f64 {
        let [a, b, c] = self.semi_axes();
        let p = THOMSEN_P;
        (((a * b).powf(p) + (a * c).powf(p) + (b * c).powf(p)) / 3.0).powf(1.0 / p)
    }

    /// The band's surface area `A = 4 pi T`, square metres.
    pub fn area(&self) -> f64 {
        4.0 * std::f64::consts::PI * self.thomsen_t()
    }

    /// Team capacity `N_max = 4 T / (0.5 dr_avoid)^2` (3.29). A team of
    /// `N_max` or more is refused.
    pub fn capacity(&self, dr_avoid: f64) -> f64 {
        let h = 0.5 * dr_avoid;
        4.0 * self.thomsen_t() / (h * h)
    }

    /// The auto dispersion radius `sqrt(A / N)` for a team of `n` (before
    /// the `1.5 dr_avoid` floor; see [`Shape::auto_spacing_floor`]).
    pub fn auto_spacing(&self, n: usize) -> f64 {
        (self.area() / n.max(1) as f64).sqrt()
    }

    /// The lowest auto dispersion radius allowed: `1.5 dr_avoid` (SPEC 1.5).
    pub fn auto_spacing_floor(dr_avoid: f64) -> f64 {
        1.5 * dr_avoid
    }
}

fn pair_kind(equal_pair: f64, third: f64) -> ShapeKind {
    if third > equal_pair {
        ShapeKind::Prolate
    } else {
        ShapeKind::Oblate
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn shape(gamma: f64, lambda: f64) -> Shape {
        Shape {
            r_star: 80.0,
            gamma,
            lambda,
            dr_in: 5.0,
            dr_out: 5.0,
        }
    }

    #[test]
    fn weighted_distance_squares_the_ratios() {
        let s = shape(2.0, 0.5);
        // Semi-axes 80, 40, 160: each lies on r = r_star.
        assert!((s.weighted_distance(&Vec3::new(80.0, 0.0, 0.0)) - 80.0).abs() < 1e-12);
        assert!((s.weighted_distance(&Vec3::new(0.0, 40.0, 0.0)) - 80.0).abs() < 1e-12);
        assert!((s.weighted_distance(&Vec3::new(0.0, 0.0, -160.0)) - 80.0).abs() < 1e-12);
        let d = Vec3::new(3.0, 4.0, 12.0);
        let expect = (9.0f64 + 4.0 * 16.0 + 0.25 * 144.0).sqrt();
        assert_eq!(s.weighted_distance(&d), expect);
    }

    #[test]
    fn band_direction_is_the_normalised_half_gradient() {
        let s = shape(2.0, 0.5);
        let d = Vec3::new(3.0, 4.0, 12.0);
        let u = s.band_direction(&d, None);
        let g = Vec3::new(3.0, 16.0, 3.0);
        assert!((u - g / g.norm()).norm() < 1e-15);
        assert!((u.norm() - 1.0).abs() < 1e-15);
        // It is the gradient direction of r: a small step along it increases r most.
        let r0 = s.weighted_distance(&d);
        let r1 = s.weighted_distance(&(d + 1e-6 * u));
        let other = Vec3::new(1.0, 0.0, 0.0);
        let r2 = s.weighted_distance(&(d + 1e-6 * other));
        assert!(r1 - r0 > r2 - r0);
    }

    #[test]
    fn band_direction_at_the_centre_takes_the_first_free_axis() {
        let s = shape(1.0, 1.0);
        let zero = Vec3::zeros();
        assert_eq!(s.band_direction(&zero, None), Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(
            s.band_direction(&zero, Some(Axis::Down)),
            Vec3::new(1.0, 0.0, 0.0)
        );
        assert_eq!(
            s.band_direction(&zero, Some(Axis::East)),
            Vec3::new(1.0, 0.0, 0.0)
        );
        assert_eq!(
            s.band_direction(&zero, Some(Axis::North)),
            Vec3::new(0.0, 1.0, 0.0)
        );
        // Just above the threshold the true direction is used.
        let tiny = Vec3::new(0.0, 0.0, 2e-9);
        assert_eq!(s.band_direction(&tiny, None), Vec3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn limiting_functions_are_zero_exactly_on_the_band_edges() {
        let s = shape(1.0, 1.0);
        assert_eq!(s.w(s.r_in()), 0.0);
        assert_eq!(s.w(s.r_out()), 0.0);
        assert_eq!(s.w(s.r_star), 0.0);
        assert!(s.in_strict_band(s.r_in()) && s.in_strict_band(s.r_out()));
        // Just outside each edge the sign is right and the slope is 1/r_star.
        let e = 1e-6;
        assert!(s.w(s.r_in() - e) > 0.0);
        assert!(s.w(s.r_out() + e) < 0.0);
        assert!((s.s_plus(s.r_in() - 8.0) - 0.1).abs() < 1e-12);
        assert!((s.s_minus(s.r_out() + 8.0) - 0.1).abs() < 1e-12);
        assert_eq!(s.s_plus(s.r_out() + 8.0), 0.0);
        assert_eq!(s.s_minus(s.r_in() - 8.0), 0.0);
        // At the centre W = r_in / r_star.
        assert!((s.w(0.0) - 75.0 / 80.0).abs() < 1e-15);
    }

    #[test]
    fn band_membership_uses_the_tolerance() {
        let s = shape(1.0, 1.0);
        let tol = 0.8;
        assert!(s.in_band(s.r_in() - tol));
        assert!(!s.in_band(s.r_in() - tol - 1e-9));
        assert!(s.in_band(s.r_out() + tol));
        assert!(!s.in_band(s.r_out() + tol + 1e-9));
        assert_eq!(s.excursion(s.r_out() + 2.0), 2.0);
        assert_eq!(s.excursion(s.r_in() - 3.0), 3.0);
        assert_eq!(s.excursion(s.r_star), 0.0);
    }

    #[test]
    fn thomsen_area_of_a_sphere_is_exact() {
        let s = shape(1.0, 1.0);
        assert!((s.area() - 4.0 * std::f64::consts::PI * 6400.0).abs() < 1e-6);
        assert!((s.capacity(5.0) - 4096.0).abs() < 1e-9);
        // Auto spacing of the sphere row (SPEC section 2 says about 90).
        assert!((s.auto_spacing(10) - 89.68).abs() < 0.01);
    }

    #[test]
    fn auto_spacing_matches_the_reference_table() {
        // SPEC section 2, column "auto would give".
        let cases = [
            (80.0, 1.0, 0.7, 10, 102.0),
            (80.0, 1.0, 2.0, 4, 118.0),
            (80.0, 1.0, 1.0, 10, 90.0),
            (70.0, 1.0, 1.0, 4, 124.0),
            (70.0, 1.0, 1.0, 5, 111.0),
            (70.0, 1.0, 1.0, 6, 101.0),
        ];
        for (r_star, gamma, lambda, n, expect) in cases {
            let s = Shape {
                r_star,
                gamma,
                lambda,
                dr_in: 5.0,
                dr_out: 5.0,
            };
            let got = s.auto_spacing(n);
            assert!((got - expect).abs() < 0.5, "{r_star} {lambda} {n}: {got}");
        }
    }

    #[test]
    fn shapes_are_named_by_their_semi_axes() {
        assert_eq!(shape(1.0, 1.0).kind(), ShapeKind::Sphere);
        assert_eq!(shape(1.0, 0.7).kind(), ShapeKind::Prolate);
        assert_eq!(shape(1.0, 2.0).kind(), ShapeKind::Oblate);
        assert_eq!(shape(2.0, 2.0).kind(), ShapeKind::Prolate);
        assert_eq!(shape(0.5, 0.5).kind(), ShapeKind::Oblate);
        assert_eq!(shape(2.0, 0.5).kind(), ShapeKind::Triaxial);
    }
}
