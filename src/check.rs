//! `formationd check`: the values derived from a valid configuration, for
//! people to read before they fly or simulate.

use std::fmt::Write as _;

use crate::config::{CentreMotion, Config, InitialPositions, Spacing, WaypointStart};
use crate::field::Shape;

/// Up-positive altitude of a NED vector, without a negative zero.
fn alt(p: &crate::field::Vec3) -> f64 {
    0.0 - p.z
}

/// A fence floor or ceiling for people: `alt 10 m`, or `none`.
fn alt_limit(a: f64) -> String {
    if a.is_finite() {
        format!("alt {a} m")
    } else {
        "none".into()
    }
}

/// The team size a configuration flies or simulates, if it says.
pub fn team_size(config: &Config) -> Option<usize> {
    config.simulate.as_ref().map(|s| match &s.initial {
        InitialPositions::RandomBox { agents, .. } => *agents,
        InitialPositions::Explicit(v) => v.len(),
    })
}

/// The derived values of a configuration, as text.
pub fn describe(config: &Config) -> String {
    let f = &config.formation;
    let s = &f.shape;
    let [a, b, c] = s.semi_axes();
    let mut out = String::new();
    let _ = writeln!(out, "{}: valid", config.source.display());
    let _ = writeln!(
        out,
        "shape: {} with semi-axes north {a:.3} m, east {b:.3} m, down {c:.3} m",
        s.kind().describe()
    );
    let _ = writeln!(
        out,
        "band: r_in {:.3} .. r_out {:.3} (r_star {:.3}, tolerance {:.3})",
        s.r_in(),
        s.r_out(),
        s.r_star,
        s.tol()
    );
    let _ = writeln!(out, "surface area: {:.1} m^2", s.area());
    let _ = writeln!(
        out,
        "capacity: N_max = {:.1} (teams of {} or more are refused)",
        f.capacity(),
        f.capacity().ceil()
    );
    let n = team_size(config);
    match (f.r_spacing, n) {
        (Spacing::Fixed(v), Some(n)) => {
            let _ = writeln!(
                out,
                "r_spacing: {v:.3} m (fixed); auto would give {:.3} m for the team of {n}",
                s.auto_spacing(n)
            );
        }
        (Spacing::Fixed(v), None) => {
            let _ = writeln!(out, "r_spacing: {v:.3} m (fixed)");
        }
        (Spacing::Auto, Some(n)) => {
            let _ = writeln!(
                out,
                "r_spacing: auto = {:.3} m for the team of {n} (floor 1.5 dr_avoid = {:.3} m)",
                f.spacing_for(n).0,
                Shape::auto_spacing_floor(f.dr_avoid)
            );
        }
        (Spacing::Auto, None) => {
            let _ = writeln!(
                out,
                "r_spacing: auto, sqrt(A / N) for the current team (floor {:.3} m)",
                Shape::auto_spacing_floor(f.dr_avoid)
            );
        }
    }
    let _ = writeln!(
        out,
        "field: gain {} (m/s per unit), v_max {} m/s, dr_avoid {} m, dispersion {}",
        f.gain,
        f.v_max,
        f.dr_avoid,
        f.dispersion.name()
    );
    let ff = if config.centre.feedforward {
        "on"
    } else {
        "off"
    };
    match &config.centre.motion {
        CentreMotion::Static(p) => {
            let _ = writeln!(
                out,
                "centre: static at n {:.3}, e {:.3}, alt {:.3} (feedforward {ff})",
                p.x,
                p.y,
                alt(p)
            );
        }
        CentreMotion::Waypoints {
            points,
            speed,
            looped,
            start,
        } => {
            let path = crate::centre::WaypointPath::new(points.clone(), *speed, *looped);
            let when = match start {
                WaypointStart::Immediately => "at once".to_string(),
                WaypointStart::WhenFormed => "when formed".to_string(),
                WaypointStart::At(t) => format!("at UNIX time {t}"),
            };
            let _ = writeln!(
                out,
                "centre: {} waypoints, {:.1} m at {speed} m/s ({:.1} s){}, starting {when} (feedforward {ff})",
                points.len(),
                path.length(),
                path.length() / speed,
                if *looped { ", looping" } else { "" }
            );
        }
        CentreMotion::Follow { sysid, offset } => {
            let _ = writeln!(
                out,
                "centre: follows system {sysid} with offset n {:.3}, e {:.3}, alt {:.3} (feedforward {ff})",
                offset.x, offset.y, alt(offset)
            );
        }
    }
    if let Some(sf) = &config.safety {
        let l = &sf.limits;
        let _ = writeln!(
            out,
            "safety: v_max_h {} m/s, v_max_up {} m/s, v_max_down {} m/s, a_max {} m/s^2, min_alt {}, battery_min {}, breach action {}",
            l.v_max_h,
            l.v_max_up,
            l.v_max_down,
            l.a_max,
            l.min_alt.map(|m| format!("{m} m")).unwrap_or_else(|| "none".into()),
            sf.battery_min.map(|b| format!("{b} %")).unwrap_or_else(|| "none".into()),
            sf.breach_action.name()
        );
    }
    if let Some(fence) = &config.fence {
        let m = fence.margins();
        let shape = match fence.polygon() {
            Some(p) => format!("polygon of {} corners", p.len()),
            None => "cylinder".to_string(),
        };
        let _ = writeln!(
            out,
            "fence: {shape}, floor {}, ceiling {}, soft margin {} m, hard margin {} m, return speed {} m/s",
            alt_limit(fence.floor_alt()),
            alt_limit(fence.ceiling_alt()),
            m.soft,
            m.hard,
            m.return_speed
        );
    }
    if let Some(flight) = &config.flight {
        for v in &flight.vehicles {
            if let Some(w) = v.breach_action.warning() {
                let _ = writeln!(out, "warning: {}: {w}", v.name);
            }
        }
    }
    for w in fence_warnings(config) {
        let _ = writeln!(out, "warning: {w}");
    }
    if let Some(sim) = &config.simulate {
        let _ = writeln!(
            out,
            "simulate: {} steps of {} s, seed {}, {} agents{}, {} events",
            sim.steps,
            sim.dt,
            sim.seed,
            n.unwrap_or(0),
            sim.planar
                .map(|a| format!(", {} held", a.name()))
                .unwrap_or_default(),
            sim.events.len()
        );
    }
    out
}

/// Points of the band's outer surface around each centre (the static one
/// or every waypoint) that leave the fence horizontally: one warning per
/// centre, with the largest distance outside. (A band below the floor is
/// refused when the configuration is loaded.)
pub fn fence_warnings(config: &Config) -> Vec<String> {
    let Some(fence) = &config.fence else {
        return Vec::new();
    };
    let s = &config.formation.shape;
    let [a, b, _] = s.semi_axes();
    let scale = s.r_out() / s.r_star;
    let (a, b) = (a * scale, b * scale);
    let centres: Vec<(String, crate::field::Vec3)> = match &config.centre.motion {
        CentreMotion::Static(c) => vec![("the centre".into(), *c)],
        CentreMotion::Waypoints { points, .. } => points
            .iter()
            .enumerate()
            .map(|(i, p)| (format!("waypoint {i}"), *p))
            .collect(),
        CentreMotion::Follow { .. } => Vec::new(),
    };
    let mut out = Vec::new();
    for (what, c) in centres {
        let worst = (0..360)
            .filter_map(|k| {
                let t = (k as f64).to_radians();
                fence.horizontal(c.x + a * t.cos(), c.y + b * t.sin())
            })
            .map(|bd| -bd.distance)
            .fold(f64::NEG_INFINITY, f64::max);
        if worst > 0.0 {
            out.push(format!(
                "the band around {what} (n {:.1}, e {:.1}) reaches {worst:.2} m beyond the fence: vehicles there will be held at the fence, not in the band",
                c.x, c.y
            ));
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::path::Path;

    const BASE: &str = "[formation]\nr_star = 20\ndr_in = 2\ndr_out = 2\ndr_avoid = 3\nr_spacing = \"auto\"\nv_max = 5\n";

    fn config(extra: &str) -> Config {
        Config::parse(&format!("{BASE}{extra}"), Path::new("t.toml")).unwrap()
    }

    #[test]
    fn a_band_leaving_the_fence_is_a_warning() {
        let inside = config(
            "[centre]\nposition = { n = 0, e = 0, alt = 30 }\n[fence]\nkind = \"cylinder\"\nradius = 23\n",
        );
        assert!(fence_warnings(&inside).is_empty());
        assert!(!describe(&inside).contains("warning:"));
        let crossing = config(
            "[centre]\nposition = { n = 0, e = 0, alt = 30 }\n[fence]\nkind = \"cylinder\"\nradius = 14\n",
        );
        let w = fence_warnings(&crossing);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("reaches 8.00 m beyond the fence"), "{w:?}");
        assert!(describe(&crossing).contains("warning: the band around the centre"));
        // Waypoints: only the one near the wall warns.
        let wp = config(
            "[centre]\nwaypoints = [{ n = 0, e = 0, alt = 30 }, { n = 60, e = 0, alt = 30 }]\nspeed = 1\n[fence]\nkind = \"polygon\"\npoints = [{ n = -30, e = -30 }, { n = 70, e = -30 }, { n = 70, e = 30 }, { n = -30, e = 30 }]\n",
        );
        let w = fence_warnings(&wp);
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("waypoint 1"), "{w:?}");
    }
}
