//! The offline runner: the same field as the daemon, particles that move
//! exactly with their command (`p += v dt`), no sockets, no clock.
//!
//! Deterministic: the same configuration and seed give byte-identical logs
//! and summaries. Time is `step * dt` seconds; positions are fleet-frame NED.

use std::io::Write;

use crate::centre::WaypointPath;
use crate::config::{
    CentreMotion, Config, EventAction, Formation, InitialPositions, SimulateConfig, WaypointStart,
};
use crate::field::{fleet_tick, Dispersion, FieldParams, Vec3};
use crate::log::{LogRow, LOG_HEADER};

/// Pairs are checked against `dr_avoid` from this step on (SPEC section 2).
pub const PAIR_CHECK_FROM_STEP: u64 = 500;

/// What can stop a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The configuration has no `[simulate]` block.
    #[error("{0}: has no [simulate] block to run")]
    NoSimulateBlock(String),
    /// A centre that follows a vehicle needs a live vehicle.
    #[error(
        "{0}: centre.follow needs a live target vehicle; simulate runs static or waypoint centres"
    )]
    FollowUnsupported(String),
    /// Writing the log failed.
    #[error("writing the log: {0}")]
    Io(#[from] std::io::Error),
    /// A file could not be created or written.
    #[error("{}: {source}", path.display())]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The report could not be written.
    #[error(transparent)]
    Report(#[from] crate::report::ReportError),
}

/// Options from the command line.
#[derive(Debug, Clone, Copy, Default)]
pub struct SimOptions {
    /// Override the configured dispersion mode.
    pub dispersion: Option<Dispersion>,
}

/// What a run showed (SPEC section 0 definitions of "in the band" and "formed").
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Steps run.
    pub steps: u64,
    /// Agents at the end.
    pub agents: usize,
    /// Agents in the band (with tolerance) at the end.
    pub in_band: usize,
    /// Largest excursion outside the strict band at the end (weighted-distance units).
    pub final_excursion: f64,
    /// `r_star` at the end, to express excursions relative to it.
    pub r_star: f64,
    /// Largest excursion at any step from the first formed step on (`None` if never formed).
    pub excursion_after_formed: Option<f64>,
    /// Smallest pair distance over the run and the step it happened.
    pub min_pair: Option<(f64, u64)>,
    /// Smallest pair distance at the end.
    pub min_pair_final: Option<f64>,
    /// Pair-steps closer than `dr_avoid` from step 500 on.
    pub close_pairs_after_500: u64,
    /// First step from which the formation stayed formed to the end.
    pub formed_from: Option<u64>,
    /// First step the formation was formed at all.
    pub first_formed: Option<u64>,
    /// Whether the formation is formed at the end.
    pub formed_at_end: bool,
    /// The `r_spacing` in force at the end.
    pub r_spacing: f64,
    /// The `dr_avoid` in force at the end.
    pub dr_avoid: f64,
}

impl Summary {
    /// The summary as lines for people.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let rel = |x: f64| x / self.r_star;
        s += &format!(
            "agents in the band at the end: {} of {}\n",
            self.in_band, self.agents
        );
        s += &format!(
            "largest excursion outside the band at the end: {:.6} ({:.2e} r_star)\n",
            self.final_excursion,
            rel(self.final_excursion)
        );
        if let Some(x) = self.excursion_after_formed {
            s += &format!(
                "largest excursion after first forming: {:.6} ({:.2e} r_star)\n",
                x,
                rel(x)
            );
        }
        match self.min_pair {
            Some((d, step)) => s += &format!(
                "smallest pair distance: {d:.4} over the run (step {step}), {:.4} at the end (dr_avoid {}, r_spacing {:.4})\n",
                self.min_pair_final.unwrap_or(f64::NAN),
                self.dr_avoid,
                self.r_spacing
            ),
            None => s += "smallest pair distance: - (fewer than two agents)\n",
        }
        if self.close_pairs_after_500 == 0 {
            s += &format!("pairs within dr_avoid after step {PAIR_CHECK_FROM_STEP}: none\n");
        } else {
            s += &format!(
                "pairs within dr_avoid after step {PAIR_CHECK_FROM_STEP}: {} pair-steps\n",
                self.close_pairs_after_500
            );
        }
        match self.formed_from {
            Some(step) => s += &format!("formed from step {step} to the end\n"),
            None => s += "did not stay formed to the end\n",
        }
        s
    }
}

/// SplitMix64: a tiny, fixed, well-known generator, so that a seed gives
/// the same start positions on every platform and forever.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [-h, h).
    pub fn symmetric(&mut self, h: f64) -> f64 {
        (2.0 * self.next_f64() - 1.0) * h
    }
}

/// The centre's motion during a simulation.
enum SimCentre {
    Static(Vec3),
    Path {
        path: WaypointPath,
        /// Time the motion began, once known.
        t0: Option<f64>,
        when_formed: bool,
    },
}

impl SimCentre {
    fn sample(&self, t: f64) -> (Vec3, Vec3) {
        match self {
            SimCentre::Static(c) => (*c, Vec3::zeros()),
            SimCentre::Path { path, t0, .. } => match t0 {
                Some(t0) => path.sample(t - t0),
                None => path.sample(0.0),
            },
        }
    }
}

/// Build the field parameters for the current formation and team size.
pub fn field_params(
    f: &Formation,
    team: usize,
    feedforward: bool,
    sim: &SimulateConfig,
    opts: &SimOptions,
) -> FieldParams {
    FieldParams {
        shape: f.shape,
        dr_avoid: f.dr_avoid,
        r_spacing: f.spacing_for(team).0,
        gain: f.gain,
        v_max: f.v_max,
        dispersion: opts.dispersion.unwrap_or(f.dispersion),
        feedforward,
        avoid_priority: f.avoid_priority.unwrap_or(false),
        held: sim.planar,
    }
}

fn random_start(rng: &mut SplitMix64, centre: Vec3, half_width: f64) -> Vec3 {
    let x = rng.symmetric(half_width);
    let y = rng.symmetric(half_width);
    let z = rng.symmetric(half_width);
    centre + Vec3::new(x, y, z)
}

/// The smallest pair distance and how many pairs are closer than `limit`
/// (the separation monitor's one pass; naive O(N^2): a metric, not the
/// control path).
fn pair_stats(agents: &[(u32, Vec3)], limit: f64) -> (Option<f64>, u64) {
    let (close, min) = crate::safety::pair_summary(agents, limit);
    (min, close.len() as u64)
}

/// Run the configuration's `[simulate]` block. Rows go to `log` when
/// given; `progress(step, steps)` is called every step.
pub fn run(
    config: &Config,
    opts: &SimOptions,
    mut log: Option<&mut dyn Write>,
    mut progress: impl FnMut(u64, u64),
) -> Result<Summary, SimError> {
    let name = config.source.display().to_string();
    let sim = config
        .simulate
        .as_ref()
        .ok_or_else(|| SimError::NoSimulateBlock(name.clone()))?;
    let mut centre = match &config.centre.motion {
        CentreMotion::Static(c) => SimCentre::Static(*c),
        CentreMotion::Waypoints {
            points,
            speed,
            looped,
            start,
        } => SimCentre::Path {
            path: WaypointPath::new(points.clone(), *speed, *looped),
            // A UTC start has no meaning offline: the run's t = 0 stands for it.
            t0: match start {
                WaypointStart::Immediately | WaypointStart::At(_) => Some(0.0),
                WaypointStart::WhenFormed => None,
            },
            when_formed: *start == WaypointStart::WhenFormed,
        },
        CentreMotion::Follow { .. } => return Err(SimError::FollowUnsupported(name)),
    };
    let feedforward = config.centre.feedforward;
    let mut rng = SplitMix64::new(sim.seed);
    let (c0, _) = centre.sample(0.0);
    let (mut agents, half_width): (Vec<(u32, Vec3)>, f64) = match &sim.initial {
        InitialPositions::RandomBox { agents, half_width } => (
            (1..=*agents as u32)
                .map(|id| (id, random_start(&mut rng, c0, *half_width)))
                .collect(),
            *half_width,
        ),
        InitialPositions::Explicit(v) => (
            v.iter()
                .enumerate()
                .map(|(i, p)| (i as u32 + 1, *p))
                .collect(),
            2.0 * config.formation.shape.r_star,
        ),
    };
    let mut next_id = agents.len() as u32 + 1;
    let mut formation = config.formation;
    let mut params = field_params(&formation, agents.len(), feedforward, sim, opts);
    let mut events = sim.events.iter().peekable();

    let mut summary = Summary {
        steps: sim.steps,
        agents: 0,
        in_band: 0,
        final_excursion: 0.0,
        r_star: formation.shape.r_star,
        excursion_after_formed: None,
        min_pair: None,
        min_pair_final: None,
        close_pairs_after_500: 0,
        formed_from: None,
        first_formed: None,
        formed_at_end: false,
        r_spacing: params.r_spacing,
        dr_avoid: params.dr_avoid,
    };
    if let Some(w) = log.as_deref_mut() {
        writeln!(w, "{LOG_HEADER}")?;
    }

    for step in 0..sim.steps {
        let mut team_changed = false;
        while let Some(e) = events.next_if(|e| e.step == step) {
            match &e.action {
                EventAction::Add(at) => {
                    let (c, _) = centre.sample(step as f64 * sim.dt);
                    let p = at.unwrap_or_else(|| random_start(&mut rng, c, half_width));
                    agents.push((next_id, p));
                    next_id += 1;
                    team_changed = true;
                }
                EventAction::Remove(id) => {
                    agents.retain(|(a, _)| a != id);
                    team_changed = true;
                }
                EventAction::Set(f) => {
                    formation = *f;
                    team_changed = true;
                }
            }
        }
        if team_changed {
            params = field_params(&formation, agents.len(), feedforward, sim, opts);
        }
        let t = step as f64 * sim.dt;
        let (c, _) = centre.sample(t);
        // The centre's velocity as its displacement over this step: exact
        // for particles that move `v dt`, also across a waypoint corner or
        // the final stop, where the instantaneous velocity jumps mid-step.
        let (c_next, _) = centre.sample(t + sim.dt);
        let c_dot = (c_next - c) / sim.dt;
        if let Some(axis) = sim.planar {
            let k = axis.index();
            for (_, p) in agents.iter_mut() {
                p[k] = c[k];
            }
        }
        let terms = fleet_tick(&params, &agents, c, c_dot, &[]);

        // Metrics of the positions at the start of this step.
        let shape = &params.shape;
        let in_band = terms.iter().filter(|t| shape.in_band(t.r)).count();
        let excursion = terms
            .iter()
            .map(|t| shape.excursion(t.r))
            .fold(0.0, f64::max);
        let (min_pair, close) = pair_stats(&agents, params.dr_avoid);
        note_step(
            &mut summary,
            step,
            in_band == agents.len() && close == 0,
            excursion,
            min_pair,
            close,
        );

        if let SimCentre::Path {
            t0: t0 @ None,
            when_formed: true,
            ..
        } = &mut centre
        {
            if summary.first_formed.is_some() {
                // Start the motion at the next step.
                *t0 = Some(t + sim.dt);
            }
        }

        if let Some(w) = log.as_deref_mut() {
            for ((id, p), tm) in agents.iter().zip(&terms) {
                let row = LogRow {
                    step,
                    t,
                    id: *id,
                    pos: [p.x, p.y, p.z],
                    vel: [tm.v.x, tm.v.y, tm.v.z],
                    centre: [c.x, c.y, c.z],
                    r: tm.r,
                    r_spacing: params.r_spacing,
                    r_star: shape.r_star,
                    r_in: shape.r_in(),
                    r_out: shape.r_out(),
                    gamma: shape.gamma,
                    lambda: shape.lambda,
                    dr_avoid: params.dr_avoid,
                };
                row.write_csv(&mut &mut *w)?;
            }
        }

        for ((_, p), tm) in agents.iter_mut().zip(&terms) {
            *p += tm.v * sim.dt;
        }
        progress(step + 1, sim.steps);
    }

    // The final state, after the last step's motion.
    let t_end = sim.steps as f64 * sim.dt;
    let (c, _) = centre.sample(t_end);
    if let Some(axis) = sim.planar {
        let k = axis.index();
        for (_, p) in agents.iter_mut() {
            p[k] = c[k];
        }
    }
    let shape = &params.shape;
    let rs: Vec<f64> = agents
        .iter()
        .map(|(_, p)| shape.weighted_distance(&(p - c)))
        .collect();
    let (min_final, close_final) = pair_stats(&agents, params.dr_avoid);
    summary.agents = agents.len();
    summary.in_band = rs.iter().filter(|r| shape.in_band(**r)).count();
    summary.final_excursion = rs.iter().map(|r| shape.excursion(*r)).fold(0.0, f64::max);
    summary.min_pair_final = min_final;
    summary.formed_at_end = summary.in_band == agents.len() && close_final == 0;
    if !summary.formed_at_end {
        summary.formed_from = None;
    }
    summary.r_star = shape.r_star;
    summary.r_spacing = params.r_spacing;
    summary.dr_avoid = params.dr_avoid;
    if let Some(w) = log {
        w.flush()?;
    }
    Ok(summary)
}

fn note_step(
    s: &mut Summary,
    step: u64,
    formed: bool,
    excursion: f64,
    min_pair: Option<f64>,
    close: u64,
) {
    if formed {
        if s.formed_from.is_none() {
            s.formed_from = Some(step);
        }
        if s.first_formed.is_none() {
            s.first_formed = Some(step);
        }
    } else {
        s.formed_from = None;
    }
    if s.first_formed.is_some() {
        let prev = s.excursion_after_formed.unwrap_or(0.0);
        s.excursion_after_formed = Some(prev.max(excursion));
    }
    if let Some(d) = min_pair {
        if s.min_pair.is_none_or(|(m, _)| d < m) {
            s.min_pair = Some((d, step));
        }
    }
    if step >= PAIR_CHECK_FROM_STEP {
        s.close_pairs_after_500 += close;
    }
}

/// `formationd simulate`: run with a progress display, writing the log to
/// `out` and/or a report (log, figures, HTML page) into `report`.
pub fn run_to_files(
    config: &Config,
    opts: &SimOptions,
    out: Option<std::path::PathBuf>,
    report: Option<std::path::PathBuf>,
) -> Result<Summary, SimError> {
    let file_err = |path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| SimError::File { path, source }
    };
    let log_path = match (&out, &report) {
        (Some(p), _) => Some(p.clone()),
        (None, Some(dir)) => Some(dir.join("log.csv")),
        (None, None) => None,
    };
    if let Some(dir) = &report {
        std::fs::create_dir_all(dir).map_err(file_err(dir))?;
    }
    let steps = config.simulate.as_ref().map(|s| s.steps).unwrap_or(0);
    let mut progress = crate::progress::Progress::new(steps, "simulate");
    let mut tick = |step: u64, _total: u64| {
        if step.is_multiple_of(100) || step == steps {
            progress.set(step, "");
        }
    };
    let summary = match &log_path {
        Some(path) => {
            let file = std::fs::File::create(path).map_err(file_err(path))?;
            let mut w = std::io::BufWriter::new(file);
            let s = run(config, opts, Some(&mut w), &mut tick)?;
            w.flush().map_err(file_err(path))?;
            s
        }
        None => run(config, opts, None, &mut tick)?,
    };
    progress.finish(if summary.formed_at_end {
        "formed"
    } else {
        "not formed"
    });
    if let (Some(dir), Some(log)) = (&report, &log_path) {
        let f = &config.formation;
        let mode = opts.dispersion.unwrap_or(f.dispersion);
        let parameters = vec![
            ("r_star".to_string(), format!("{} m", f.shape.r_star)),
            (
                "gamma, lambda".to_string(),
                format!("{}, {}", f.shape.gamma, f.shape.lambda),
            ),
            (
                "dr_in, dr_out".to_string(),
                format!("{} m, {} m", f.shape.dr_in, f.shape.dr_out),
            ),
            ("dr_avoid".to_string(), format!("{} m", f.dr_avoid)),
            ("r_spacing".to_string(), format!("{}", f.r_spacing)),
            ("gain".to_string(), format!("{} m/s per unit", f.gain)),
            ("v_max".to_string(), format!("{} m/s", f.v_max)),
            ("dispersion".to_string(), mode.name().to_string()),
            ("steps".to_string(), steps.to_string()),
        ];
        let summary_rows = summary
            .render()
            .lines()
            .map(|l| match l.split_once(": ") {
                Some((k, v)) => (k.to_string(), v.to_string()),
                None => (l.to_string(), String::new()),
            })
            .collect();
        let page = crate::report::write_report(
            dir,
            &crate::report::ReportInfo {
                title: format!("simulate {}", config.source.display()),
                parameters,
                summary: summary_rows,
                log: log.clone(),
            },
        )?;
        eprintln!("report: {}", page.display());
    }
    Ok(summary)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_is_the_published_sequence() {
        // First outputs for seed 1234567 (reference values of the algorithm).
        let mut r = SplitMix64::new(1234567);
        assert_eq!(r.next_u64(), 6457827717110365317);
        assert_eq!(r.next_u64(), 3203168211198807973);
        let mut r = SplitMix64::new(7);
        for _ in 0..1000 {
            let x = r.next_f64();
            assert!((0.0..1.0).contains(&x));
        }
    }
}
