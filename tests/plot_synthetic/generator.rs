//! A synthetic formation log for the plot and report tests: agents that move
//! from scattered starts onto an ellipsoid (r -> r_star along their own
//! direction from the centre), one joining midway, one leaving, one dropping
//! out for a while and coming back. Positions in the fleet frame (NED metres).

use std::path::Path;

use formationd::log::{LogRow, LogWriter};

/// Band parameters of the synthetic run (thesis row 4.1.1, prolate).
pub const R_STAR: f64 = 80.0;
/// Inner band edge.
pub const R_IN: f64 = 75.0;
/// Outer band edge.
pub const R_OUT: f64 = 85.0;
/// North / east semi-axis ratio.
pub const GAMMA: f64 = 1.0;
/// North / down semi-axis ratio.
pub const LAMBDA: f64 = 0.7;
/// Centre, NED metres (alt 100 m).
pub const CENTRE: [f64; 3] = [10.0, -20.0, -100.0];

/// How an agent takes part in the run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Presence {
    /// From the first step to the last.
    Always,
    /// From this fraction of the run on.
    JoinsAt(f64),
    /// Until this fraction of the run.
    LeavesAt(f64),
    /// Absent between these fractions of the run.
    Gap(f64, f64),
}

/// The agents: (id, presence). Ids need not be contiguous.
pub fn agents(n: usize) -> Vec<(u32, Presence)> {
    (0..n)
        .map(|k| {
            let id = k as u32 + 1;
            let presence = match k {
                1 => Presence::LeavesAt(0.7),
                3 => Presence::Gap(0.3, 0.4),
                _ if k == n - 1 => Presence::JoinsAt(0.5),
                _ => Presence::Always,
            };
            // Make the last id non-contiguous, as sysids can be.
            let id = if k == n - 1 { id + 10 } else { id };
            (id, presence)
        })
        .collect()
}

/// Whether an agent with `presence` is logged at step `s` of `steps`.
pub fn present(presence: Presence, s: u64, steps: u64) -> bool {
    let f = s as f64 / steps as f64;
    match presence {
        Presence::Always => true,
        Presence::JoinsAt(a) => f >= a,
        Presence::LeavesAt(b) => f < b,
        Presence::Gap(a, b) => !(a..b).contains(&f),
    }
}

fn weighted(d: [f64; 3]) -> f64 {
    (d[0] * d[0] + GAMMA * GAMMA * d[1] * d[1] + LAMBDA * LAMBDA * d[2] * d[2]).sqrt()
}

/// The rows of `n` agents over `steps` steps (dt = 1 s).
pub fn rows(n: usize, steps: u64) -> Vec<LogRow> {
    let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut rand = move || {
        // xorshift64*: deterministic starts.
        seed ^= seed >> 12;
        seed ^= seed << 25;
        seed ^= seed >> 27;
        (seed.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    };
    let agents = agents(n);
    // Start offsets from the centre in a box of +-2 r_star (never at the centre).
    let starts: Vec<[f64; 3]> = agents
        .iter()
        .map(|_| {
            let mut d = [0.0; 3];
            for x in &mut d {
                *x = (rand() * 4.0 - 2.0) * R_STAR;
            }
            if weighted(d) < 1.0 {
                d[0] += 10.0;
            }
            d
        })
        .collect();
    let tau = steps as f64 / 10.0;
    let mut out = Vec::new();
    for s in 0..steps {
        let t = s as f64;
        for ((id, presence), d0) in agents.iter().zip(&starts) {
            if !present(*presence, s, steps) {
                continue;
            }
            // Weighted radius goes from r(d0) to r_star exponentially.
            let r0 = weighted(*d0);
            let target = R_STAR / r0;
            let decay = (-t / tau).exp();
            let scale = target + (1.0 - target) * decay;
            let dscale = -(1.0 - target) * decay / tau;
            let pos = [0, 1, 2].map(|k| CENTRE[k] + d0[k] * scale);
            let vel = [0, 1, 2].map(|k| d0[k] * dscale);
            out.push(LogRow {
                step: s,
                t,
                id: *id,
                pos,
                vel,
                centre: CENTRE,
                r: r0 * scale,
                r_spacing: if s < steps / 2 { 95.0 } else { 90.0 },
                r_star: R_STAR,
                r_in: R_IN,
                r_out: R_OUT,
                gamma: GAMMA,
                lambda: LAMBDA,
                dr_avoid: 5.0,
            });
        }
    }
    out
}

/// Writes the log of `n` agents over `steps` steps to `path`.
pub fn write_log(path: &Path, n: usize, steps: u64) {
    let mut w = LogWriter::create(path).expect("create log");
    for row in rows(n, steps) {
        w.write_row(&row).expect("write row");
    }
    w.flush().expect("flush log");
}
