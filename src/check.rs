//! `formationd check`: the values derived from a valid configuration, for
//! people to read before they fly or simulate.

use std::fmt::Write as _;

use crate::config::{CentreMotion, Config, InitialPositions, Spacing, WaypointStart};
use crate::field::Shape;

/// Up-positive altitude of a NED vector, without a negative zero.
fn alt(p: &crate::field::Vec3) -> f64 {
    0.0 - p.z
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
