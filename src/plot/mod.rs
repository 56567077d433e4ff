//! SVG figures of a formation run, from its CSV log ([`crate::log`]), in the
//! manner of the thesis' chapter 4.
//!
//! [`plot_log`] reads a log and writes, into one directory:
//!
//! - `formation.svg`: the formation in three views (top: east vs north; side:
//!   north vs alt; front: east vs alt; alt = -d, up-positive metres), with the
//!   band's inner and outer ellipses (semi-axes r along north, r/gamma along
//!   east, r/lambda along down, for r = r_in and r_out) and the r_star surface
//!   around the final centre, each trajectory fading with time (older =
//!   lighter, see [`fade_class`]), start positions as squares, final positions as dots (a ring
//!   for an agent that left before the end). Views share nothing but the
//!   data; each has equal scales on its two axes, so ellipses keep their shape.
//!   An axis-aligned ellipsoid seen along an axis has the cross-section
//!   through its centre as outline, so the drawn ellipses are the band's
//!   silhouettes: an agent in the band appears inside the outer one, and
//!   inside the inner one too when it sits on the near or far side.
//! - `distance.svg`: each agent's weighted distance r (SPEC 1.1) against time,
//!   with the band's r_in, r_star and r_out as lines (steps where they change).
//! - `pairs.svg`: distances between agents against time, with dr_avoid and
//!   r_spacing. Up to [`MAX_PAIR_TRACES`] pairs every pair is drawn; for larger
//!   teams each agent's distance to its nearest neighbour is drawn instead (N
//!   lines rather than N(N-1)/2: the collision and spacing questions are about
//!   the nearest neighbour).
//! - `speed.svg`: each agent's commanded speed |v| against time.
//!
//! Agents that join or leave are lines that start or end: a line is never
//! drawn across steps in which its agent (or pair) was not logged. Points are
//! decimated in pixel space ([`decimate`]), so a figure holds a few thousand
//! points per line whatever the length of the run.
//!
//! Every drawn element carries a class (`trajectory`, `trace`, `band r_in`,
//! `final`, ...) and, where it belongs to one agent, `data-agent="ID"`
//! (`data-pair="I-J"` for pairs), so figures can be checked by machine.

pub mod decimate;
pub mod svg;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub use crate::log::{read_log, FleetLog, LogError, LogRow};

use svg::{colour, legend, pad_range, Frame, LegendEntry, Sample, Svg};

/// The figure files [`plot_log`] writes, in order.
pub const FIGURES: [&str; 4] = ["formation.svg", "distance.svg", "pairs.svg", "speed.svg"];

/// Up to this many pairs, `pairs.svg` draws every pair; beyond, each agent's
/// nearest-neighbour distance.
pub const MAX_PAIR_TRACES: usize = 15;

/// How many age classes a trajectory fades through in `formation.svg`.
pub const FADE_STEPS: usize = 5;

/// The age class (0 = oldest, lightest .. `FADE_STEPS - 1` = newest) of a
/// point at fraction `frac` (0..=1) of the run's time span. Classes halve
/// towards the start (boundaries at 1/16, 1/8, 1/4, 1/2 of the run): a
/// formation forms early and then rests, so equal classes would put the whole
/// approach into the lightest shade.
pub fn fade_class(frac: f64) -> usize {
    let mut class = 0;
    for k in 1..FADE_STEPS {
        let boundary = 0.5f64.powi((FADE_STEPS - k) as i32);
        if frac >= boundary {
            class = k;
        }
    }
    class
}

/// Stroke opacity of age class `class` (see [`fade_class`]): from 0.32 for
/// the oldest to 1 for the newest.
pub fn fade_opacity(class: usize) -> f64 {
    0.15 + 0.85 * (class + 1) as f64 / FADE_STEPS as f64
}

/// Legend rows listed before the rest are summarised.
const LEGEND_ROWS: usize = 24;

/// Why figures could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The log could not be read (the error names file, line and column).
    #[error(transparent)]
    Log(#[from] LogError),
    /// The log has a header but no rows: there is nothing to plot.
    #[error("{}: the log has no data rows, nothing to plot", path.display())]
    NoRows {
        /// The log file.
        path: PathBuf,
    },
    /// A figure could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The file or directory being written.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Reads the log at `log` and writes [`FIGURES`] into `out` (created if
/// missing). Returns the paths written, in [`FIGURES`] order.
pub fn plot_log(log: &Path, out: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let fleet = read_log(log)?;
    write_figures(&fleet, log, out)
}

/// Writes [`FIGURES`] for an already-read log into `out` (created if missing).
/// `source` is the log's path, named in the figures' titles and in errors.
pub fn write_figures(log: &FleetLog, source: &Path, out: &Path) -> Result<Vec<PathBuf>, PlotError> {
    if log.rows.is_empty() {
        return Err(PlotError::NoRows {
            path: source.to_path_buf(),
        });
    }
    std::fs::create_dir_all(out).map_err(|e| PlotError::Io {
        path: out.to_path_buf(),
        source: e,
    })?;
    let mut written = Vec::with_capacity(FIGURES.len());
    for (file, doc) in render_all(log, source) {
        let path = out.join(file);
        std::fs::write(&path, doc).map_err(|e| PlotError::Io {
            path: path.clone(),
            source: e,
        })?;
        written.push(path);
    }
    Ok(written)
}

/// Renders every figure in memory: `(file name, SVG text)` in [`FIGURES`]
/// order. `source` is the log's path, whose file name heads each figure.
pub fn render_all(log: &FleetLog, source: &Path) -> Vec<(&'static str, String)> {
    let name = source
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let docs = [
        render_formation(log, &name),
        render_distance(log, &name),
        render_pairs(log, &name),
        render_speed(log, &name),
    ];
    FIGURES.into_iter().zip(docs).collect()
}

/// Time range of the log in seconds, widened if it is a single instant.
fn time_range(log: &FleetLog) -> (f64, f64) {
    let t0 = log.steps.first().map_or(0.0, |s| s.t);
    let t1 = log.steps.last().map_or(1.0, |s| s.t);
    if t1 > t0 {
        (t0, t1)
    } else {
        (t0, t0 + 1.0)
    }
}

fn heading(log: &FleetLog, source: &str) -> String {
    let (t0, t1) = time_range(log);
    let first = log.steps.first().map_or(0, |s| s.step);
    let last = log.steps.last().map_or(0, |s| s.step);
    format!(
        "{source}: {} agents, steps {first}-{last}, t = {t0:.1}-{t1:.1} s",
        log.agents.len()
    )
}

/// Dash pattern of the trace at `index`: solid for the first pass through
/// the palette, then dashed and dotted, so traces sharing a colour differ.
fn cycle_dash(index: usize) -> &'static str {
    match (index / svg::PALETTE.len()) % 3 {
        0 => "",
        1 => "6 3",
        _ => "2 2",
    }
}

fn agent_attr(id: u32) -> String {
    format!(" data-agent=\"{id}\"")
}

// ---------------------------------------------------------------- time series

/// One line of a time-series figure, in data units (t in s, value).
struct Trace {
    label: String,
    colour: &'static str,
    /// Dash array ("" solid): tells apart traces that share a colour.
    dash: &'static str,
    extra: String,
    runs: Vec<Vec<(f64, f64)>>,
}

/// A reference line of a time-series figure (a parameter over time).
struct Band {
    label: String,
    class: &'static str,
    colour: &'static str,
    dash: &'static str,
    points: Vec<(f64, f64)>,
}

struct TimeFigure {
    id: &'static str,
    heading: String,
    title: String,
    ylabel: String,
    traces: Vec<Trace>,
    bands: Vec<Band>,
}

/// The value of a per-step parameter (taken from each step's first row) as a
/// step function over time: a point where it starts, two where it changes,
/// one at the end.
fn param_line(log: &FleetLog, f: impl Fn(&LogRow) -> f64) -> Vec<(f64, f64)> {
    let mut pts: Vec<(f64, f64)> = Vec::new();
    let mut prev: Option<f64> = None;
    for (k, s) in log.steps.iter().enumerate() {
        let Some(row) = log.step_rows(k).first() else {
            continue;
        };
        let v = f(row);
        match prev {
            None => pts.push((s.t, v)),
            Some(p) if p != v => {
                pts.push((s.t, p));
                pts.push((s.t, v));
            }
            Some(_) => {}
        }
        prev = Some(v);
    }
    if let (Some(v), Some(s)) = (prev, log.steps.last()) {
        pts.push((s.t, v));
    }
    pts
}

/// Per-agent traces of `f(row)` against time, split at gaps.
fn agent_traces(log: &FleetLog, f: impl Fn(&LogRow) -> f64) -> Vec<Trace> {
    log.agents
        .keys()
        .enumerate()
        .map(|(k, &id)| Trace {
            label: format!("agent {id}"),
            colour: colour(k),
            dash: cycle_dash(k),
            extra: agent_attr(id),
            runs: log
                .agent_runs(id)
                .into_iter()
                .map(|run| {
                    run.iter()
                        .map(|&i| (log.rows[i].t, f(&log.rows[i])))
                        .collect()
                })
                .collect(),
        })
        .collect()
}

fn render_time(fig: &TimeFigure, log: &FleetLog) -> String {
    let (width, height) = (1000.0, 560.0);
    let mut doc = Svg::new(width, height, fig.id, &fig.heading);
    doc.text(20.0, 22.0, "start", 13.0, "heading", None, &fig.heading);
    let mut ymax = f64::NEG_INFINITY;
    for tr in &fig.traces {
        for run in &tr.runs {
            for p in run {
                ymax = ymax.max(p.1);
            }
        }
    }
    for b in &fig.bands {
        for p in &b.points {
            ymax = ymax.max(p.1);
        }
    }
    let ymax = if ymax.is_finite() && ymax > 0.0 {
        ymax * 1.05
    } else {
        1.0
    };
    let frame = Frame {
        left: 80.0,
        top: 64.0,
        width: 720.0,
        height: 440.0,
        x: time_range(log),
        y: (0.0, ymax),
    };
    frame.begin(&mut doc, &fig.title, "time t (s)", &fig.ylabel);
    for tr in &fig.traces {
        let _ = writeln!(doc, "<g class=\"series\"{}>", tr.extra);
        for run in &tr.runs {
            let px: Vec<(f64, f64)> = run.iter().map(|&p| frame.map(p)).collect();
            let pts = decimate::min_max(&px, 0.5);
            if pts.len() == 1 {
                // A one-sample run (an agent logged for a single step): a dot.
                doc.circle(pts[0], 1.5, tr.colour, tr.colour, "trace point", &tr.extra);
            } else {
                doc.polyline(&pts, tr.colour, 1.3, 1.0, tr.dash, "trace", &tr.extra);
            }
        }
        doc.raw("</g>\n");
    }
    // Reference lines last, so converging traces do not hide them.
    for b in &fig.bands {
        let pts: Vec<(f64, f64)> = b.points.iter().map(|&p| frame.map(p)).collect();
        let class = format!("band {}", b.class);
        doc.polyline(&pts, b.colour, 1.5, 1.0, b.dash, &class, "");
    }
    frame.end_clip(&mut doc);
    // Reference lines first in the legend: if agents overflow it, they are
    // the ones summarised.
    let mut entries: Vec<LegendEntry> = fig
        .bands
        .iter()
        .map(|b| LegendEntry {
            label: b.label.clone(),
            colour: b.colour.to_string(),
            dash: b.dash.to_string(),
            sample: Sample::Line,
            extra: format!(" data-band=\"{}\"", b.class),
        })
        .collect();
    entries.extend(fig.traces.iter().map(|tr| LegendEntry {
        label: tr.label.clone(),
        colour: tr.colour.to_string(),
        dash: tr.dash.to_string(),
        sample: Sample::Line,
        extra: tr.extra.clone(),
    }));
    legend(&mut doc, 820.0, 64.0, &entries, LEGEND_ROWS);
    doc.finish()
}

/// `distance.svg`: weighted distance r of each agent against time, with the band.
pub fn render_distance(log: &FleetLog, source: &str) -> String {
    let fig = TimeFigure {
        id: "distance",
        heading: heading(log, source),
        title: "Weighted distance from the centre".into(),
        ylabel: "weighted distance r (m)".into(),
        traces: agent_traces(log, |r| r.r),
        bands: vec![
            Band {
                label: "r_out".into(),
                class: "r_out",
                colour: "#333333",
                dash: "6 4",
                points: param_line(log, |r| r.r_out),
            },
            Band {
                label: "r_star".into(),
                class: "r_star",
                colour: "#000000",
                dash: "",
                points: param_line(log, |r| r.r_star),
            },
            Band {
                label: "r_in".into(),
                class: "r_in",
                colour: "#333333",
                dash: "6 4",
                points: param_line(log, |r| r.r_in),
            },
        ],
    };
    render_time(&fig, log)
}

/// `speed.svg`: commanded speed |v| of each agent against time.
pub fn render_speed(log: &FleetLog, source: &str) -> String {
    let fig = TimeFigure {
        id: "speed",
        heading: heading(log, source),
        title: "Commanded speed".into(),
        ylabel: "commanded speed |v| (m/s)".into(),
        traces: agent_traces(log, LogRow::speed),
        bands: Vec::new(),
    };
    render_time(&fig, log)
}

fn dist(a: &LogRow, b: &LogRow) -> f64 {
    let dn = a.pos[0] - b.pos[0];
    let de = a.pos[1] - b.pos[1];
    let dd = a.pos[2] - b.pos[2];
    (dn * dn + de * de + dd * dd).sqrt()
}

/// A growing trace whose runs break when a step is skipped.
#[derive(Default)]
struct RunBuilder {
    runs: Vec<Vec<(f64, f64)>>,
    last_step: Option<usize>,
}

impl RunBuilder {
    fn push(&mut self, step_index: usize, p: (f64, f64)) {
        let contiguous = self.last_step.is_some_and(|s| s + 1 == step_index);
        match self.runs.last_mut() {
            Some(run) if contiguous => run.push(p),
            _ => self.runs.push(vec![p]),
        }
        self.last_step = Some(step_index);
    }
}

/// `pairs.svg`: pair distances (or nearest-neighbour distances for large
/// teams, see [`MAX_PAIR_TRACES`]) against time, with dr_avoid and r_spacing.
pub fn render_pairs(log: &FleetLog, source: &str) -> String {
    let ids: Vec<u32> = log.agents.keys().copied().collect();
    let n = ids.len();
    let all_pairs = n * n.saturating_sub(1) / 2 <= MAX_PAIR_TRACES;
    // Closest approach over the whole run: (distance, t, i, j).
    let mut closest: Option<(f64, f64, u32, u32)> = None;
    let mut note_closest = |d: f64, t: f64, i: u32, j: u32| {
        if closest.is_none_or(|c| d < c.0) {
            closest = Some((d, t, i, j));
        }
    };
    let traces: Vec<Trace> = if all_pairs {
        let mut pairs: BTreeMap<(u32, u32), RunBuilder> = BTreeMap::new();
        for (k, s) in log.steps.iter().enumerate() {
            let rows = log.step_rows(k);
            for (a, ra) in rows.iter().enumerate() {
                for rb in &rows[a + 1..] {
                    let key = (ra.id.min(rb.id), ra.id.max(rb.id));
                    let d = dist(ra, rb);
                    note_closest(d, s.t, key.0, key.1);
                    pairs.entry(key).or_default().push(k, (s.t, d));
                }
            }
        }
        pairs
            .into_iter()
            .enumerate()
            .map(|(k, ((i, j), b))| Trace {
                label: format!("agents {i} & {j}"),
                colour: colour(k),
                dash: cycle_dash(k),
                extra: format!(" data-pair=\"{i}-{j}\""),
                runs: b.runs,
            })
            .collect()
    } else {
        let mut nearest: BTreeMap<u32, RunBuilder> = BTreeMap::new();
        for (k, s) in log.steps.iter().enumerate() {
            let rows = log.step_rows(k);
            if rows.len() < 2 {
                continue;
            }
            for (a, ra) in rows.iter().enumerate() {
                let mut best = (f64::INFINITY, ra.id);
                for (b, rb) in rows.iter().enumerate() {
                    if a != b {
                        let d = dist(ra, rb);
                        if d < best.0 {
                            best = (d, rb.id);
                        }
                    }
                }
                note_closest(best.0, s.t, ra.id.min(best.1), ra.id.max(best.1));
                nearest.entry(ra.id).or_default().push(k, (s.t, best.0));
            }
        }
        ids.iter()
            .enumerate()
            .map(|(k, id)| Trace {
                label: format!("agent {id}"),
                colour: colour(k),
                dash: cycle_dash(k),
                extra: agent_attr(*id),
                runs: nearest.remove(id).map(|b| b.runs).unwrap_or_default(),
            })
            .collect()
    };
    let title = if all_pairs {
        "Distance between each pair of agents".to_string()
    } else {
        "Distance from each agent to its nearest neighbour".to_string()
    };
    let mut heading = heading(log, source);
    if let Some((d, t, i, j)) = closest {
        let _ = write!(
            heading,
            "; closest approach {d:.2} m (agents {i} & {j}, t = {t:.1} s)"
        );
    }
    let fig = TimeFigure {
        id: "pairs",
        heading,
        title,
        ylabel: if all_pairs {
            "pair distance (m)".into()
        } else {
            "nearest-neighbour distance (m)".into()
        },
        traces,
        bands: vec![
            Band {
                label: "r_spacing".into(),
                class: "r_spacing",
                colour: "#555555",
                dash: "6 4",
                points: param_line(log, |r| r.r_spacing),
            },
            Band {
                label: "dr_avoid".into(),
                class: "dr_avoid",
                colour: "#000000",
                dash: "",
                points: param_line(log, |r| r.dr_avoid),
            },
        ],
    };
    render_time(&fig, log)
}

// ---------------------------------------------------------------- formation

/// One of the three views: which coordinates go on which axis.
#[derive(Clone, Copy)]
struct View {
    name: &'static str,
    title: &'static str,
    xlabel: &'static str,
    ylabel: &'static str,
    /// Fleet NED position -> (horizontal, vertical) in metres.
    project: fn([f64; 3]) -> (f64, f64),
    /// Ellipse semi-axes for weighted radius r: (horizontal, vertical), metres.
    semi_axes: fn(f64, f64, f64) -> (f64, f64),
}

const VIEWS: [View; 3] = [
    View {
        name: "top",
        title: "Top view",
        xlabel: "east (m)",
        ylabel: "north (m)",
        project: |p| (p[1], p[0]),
        semi_axes: |r, gamma, _| (r / gamma, r),
    },
    View {
        name: "side",
        title: "Side view (from the east)",
        xlabel: "north (m)",
        ylabel: "alt (m, up)",
        project: |p| (p[0], -p[2]),
        semi_axes: |r, _, lambda| (r, r / lambda),
    },
    View {
        name: "front",
        title: "Front view (from the north)",
        xlabel: "east (m)",
        ylabel: "alt (m, up)",
        project: |p| (p[1], -p[2]),
        semi_axes: |r, gamma, lambda| (r / gamma, r / lambda),
    },
];

/// `formation.svg`: the formation in three views with the band's ellipses.
pub fn render_formation(log: &FleetLog, source: &str) -> String {
    let side = 340.0;
    let lefts = [80.0, 500.0, 920.0];
    let top = 70.0;
    let (width, height) = (1460.0, top + side + 70.0);
    let heading = heading(log, source);
    let mut doc = Svg::new(width, height, "formation", &heading);
    doc.text(20.0, 22.0, "start", 13.0, "heading", None, &heading);

    let Some(last) = log.last_row().copied() else {
        return doc.finish();
    };
    let last_step = log.steps.len() - 1;
    let (t0, t1) = time_range(log);
    let centre = last.centre;
    let band = |r: f64| r.is_finite() && r > 0.0;
    let shape_ok = band(last.gamma) && band(last.lambda);
    let radii: Vec<(&str, f64, &str, f64)> = [
        ("band r_out", last.r_out, "6 4", 1.4),
        ("band r_star", last.r_star, "1 3", 1.0),
        ("band r_in", last.r_in, "6 4", 1.4),
    ]
    .into_iter()
    .filter(|(_, r, _, _)| shape_ok && band(*r))
    .collect();

    for (view, &left) in VIEWS.iter().zip(&lefts) {
        // Data extent: every position and the outer ellipse.
        let (mut xmin, mut xmax, mut ymin, mut ymax) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for row in &log.rows {
            let (x, y) = (view.project)(row.pos);
            xmin = xmin.min(x);
            xmax = xmax.max(x);
            ymin = ymin.min(y);
            ymax = ymax.max(y);
        }
        let (cx, cy) = (view.project)(centre);
        for &(_, r, _, _) in &radii {
            let (a, b) = (view.semi_axes)(r, last.gamma, last.lambda);
            xmin = xmin.min(cx - a);
            xmax = xmax.max(cx + a);
            ymin = ymin.min(cy - b);
            ymax = ymax.max(cy + b);
        }
        // Equal scales: both axes get the larger span.
        let (x0, x1) = pad_range(xmin, xmax, 0.05);
        let (y0, y1) = pad_range(ymin, ymax, 0.05);
        let span = (x1 - x0).max(y1 - y0);
        let (xm, ym) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let frame = Frame {
            left,
            top,
            width: side,
            height: side,
            x: (xm - span / 2.0, xm + span / 2.0),
            y: (ym - span / 2.0, ym + span / 2.0),
        };
        let _ = writeln!(doc, "<g class=\"panel\" data-view=\"{}\">", view.name);
        frame.begin(&mut doc, view.title, view.xlabel, view.ylabel);
        let (sx, sy) = frame.scale();
        for &(class, r, dash, w) in &radii {
            let (a, b) = (view.semi_axes)(r, last.gamma, last.lambda);
            doc.ellipse(
                frame.map((cx, cy)),
                (a * sx, b * sy),
                "#444444",
                w,
                dash,
                class,
                &format!(" data-r=\"{r:.3}\""),
            );
        }
        for (k, &id) in log.agents.keys().enumerate() {
            let c = colour(k);
            let extra = agent_attr(id);
            let _ = writeln!(doc, "<g class=\"agent\"{extra}>");
            let runs = log.agent_runs(id);
            for run in &runs {
                fading_path(
                    &mut doc,
                    &frame,
                    log,
                    run,
                    view,
                    (t0, t1),
                    (c, cycle_dash(k)),
                    &extra,
                );
            }
            if let (Some(first), Some(end)) = (
                runs.first().and_then(|r| r.first()),
                runs.last().and_then(|r| r.last()),
            ) {
                let start = frame.map((view.project)(log.rows[*first].pos));
                doc.square(start, 3.0, c, "start", &extra);
                let end_row = &log.rows[*end];
                let p = frame.map((view.project)(end_row.pos));
                if log.step_index[*end] == last_step {
                    doc.circle(p, 4.0, c, "#000000", "final", &extra);
                } else {
                    doc.circle(p, 4.0, "#ffffff", c, "left", &extra);
                }
            }
            doc.raw("</g>\n");
        }
        frame.end_clip(&mut doc);
        doc.raw("</g>\n");
    }

    let any_left = log
        .agents
        .values()
        .any(|idx| idx.last().is_some_and(|&i| log.step_index[i] != last_step));
    let mut marks = vec![
        ("start", Sample::Square, "#444444", ""),
        ("final position", Sample::Dot, "#444444", ""),
    ];
    if any_left {
        marks.push(("last position (left)", Sample::Ring, "#444444", ""));
    }
    marks.push(("r_in, r_out", Sample::Line, "#444444", "6 4"));
    marks.push(("r_star", Sample::Line, "#444444", "1 3"));
    // Marks first: if agents overflow the legend, they are the ones summarised.
    let mut entries: Vec<LegendEntry> = marks
        .into_iter()
        .map(|(label, sample, c, dash)| LegendEntry {
            label: label.to_string(),
            colour: c.to_string(),
            dash: dash.to_string(),
            sample,
            extra: String::new(),
        })
        .collect();
    entries.extend(log.agents.keys().enumerate().map(|(k, &id)| LegendEntry {
        label: format!("agent {id}"),
        colour: colour(k).to_string(),
        dash: cycle_dash(k).to_string(),
        sample: Sample::Line,
        extra: agent_attr(id),
    }));
    let rows = ((height - top - 20.0) / 18.0) as usize;
    legend(&mut doc, 1290.0, top, &entries, rows);
    doc.text(
        20.0,
        height - 12.0,
        "start",
        12.0,
        "note",
        None,
        &format!(
            "Trajectories fade with age (older = lighter; {FADE_STEPS} shades, changing at 1/16, 1/8, 1/4 and 1/2 of t = {t0:.1}-{t1:.1} s). \
             Band around the final centre (n {:.1}, e {:.1}, alt {:.1} m); gamma {}, lambda {}.",
            centre[0],
            centre[1],
            -centre[2],
            last.gamma,
            last.lambda
        ),
    );
    doc.finish()
}

/// Draws one run of an agent as [`FADE_STEPS`] polylines, one per age class,
/// each starting where the previous ended.
#[allow(clippy::too_many_arguments)]
fn fading_path(
    doc: &mut Svg,
    frame: &Frame,
    log: &FleetLog,
    run: &[usize],
    view: &View,
    (t0, t1): (f64, f64),
    (colour, dash): (&str, &str),
    extra: &str,
) {
    let class_of = |t: f64| fade_class((t - t0) / (t1 - t0));
    let opacity = fade_opacity;
    let mut current: Vec<(f64, f64)> = Vec::new();
    let mut class = None;
    for &i in run {
        let row = &log.rows[i];
        let p = frame.map((view.project)(row.pos));
        let c = class_of(row.t);
        match class {
            Some(prev) if prev != c => {
                // Close the older piece at this point so the pieces join.
                current.push(p);
                let pts = decimate::by_distance(&current, 0.75);
                doc.polyline(&pts, colour, 1.2, opacity(prev), dash, "trajectory", extra);
                current.clear();
                current.push(p);
            }
            _ => current.push(p),
        }
        class = Some(c);
    }
    if let Some(c) = class {
        let pts = decimate::by_distance(&current, 0.75);
        doc.polyline(&pts, colour, 1.2, opacity(c), dash, "trajectory", extra);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fade_classes_halve_towards_the_start() {
        let classes: Vec<usize> = [0.0, 0.06, 0.0625, 0.124, 0.125, 0.25, 0.49, 0.5, 1.0]
            .into_iter()
            .map(fade_class)
            .collect();
        assert_eq!(classes, [0, 0, 1, 1, 2, 3, 3, 4, 4]);
        assert!((0..FADE_STEPS - 1).all(|c| fade_opacity(c) < fade_opacity(c + 1)));
        assert_eq!(fade_opacity(FADE_STEPS - 1), 1.0);
    }
}
