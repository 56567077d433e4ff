//! A self-contained HTML report of one run: its parameters, a summary table
//! and the figures of [`crate::plot`] inline.
//!
//! [`write_report`] writes the SVG figures into a directory and
//! `report.html` beside them. The page embeds the SVGs themselves (not links)
//! and its CSS in a `<style>` element, and loads nothing else: no scripts,
//! no fonts, no network, so it opens anywhere, offline, and can be mailed as
//! one file. It is written as polyglot XHTML (every element closed, text
//! escaped), so an XML parser reads it as well as a browser does.
//!
//! `simulate --report DIR` and `demo --report DIR` fill a [`ReportInfo`] and
//! call [`write_report`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::log::FleetLog;
use crate::plot::svg::escape;
use crate::plot::{self, PlotError};

/// The file name of the page inside the report directory.
pub const REPORT_FILE: &str = "report.html";

/// What a report shows besides the figures.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReportInfo {
    /// Page title and heading, e.g. "simulate config/thesis/sphere.toml".
    pub title: String,
    /// Parameters of the run as (name, value with unit) pairs, in display order.
    pub parameters: Vec<(String, String)>,
    /// Summary figures as (name, value with unit) pairs, e.g. ("formed at", "412 s").
    pub summary: Vec<(String, String)>,
    /// The run's CSV log ([`crate::log`]), which the figures are drawn from.
    pub log: PathBuf,
}

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The log could not be read or the figures not written.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// `report.html` could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The page being written.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// What a figure shows, for its caption.
const CAPTIONS: [(&str, &str); 4] = [
    (
        "formation.svg",
        "The formation in three views (top: east vs north; side: north vs alt; front: east vs alt; \
         alt up-positive). Dashed: the band's inner (r_in) and outer (r_out) ellipses around the \
         final centre; dotted: r_star. Trajectories fade with age; squares mark starts, dots final \
         positions, rings the last positions of agents that left.",
    ),
    (
        "distance.svg",
        "Weighted distance r of each agent from the centre against time, with r_in, r_star and r_out.",
    ),
    (
        "pairs.svg",
        "Distances between agents against time (every pair for small teams, each agent's nearest \
         neighbour for large ones), with the collision radius dr_avoid and the dispersion radius r_spacing.",
    ),
    (
        "speed.svg",
        "Commanded speed |v| of each agent against time.",
    ),
];

/// Reads `info.log`, writes the figures ([`plot::FIGURES`]) into `dir`
/// (created if missing) and `dir/report.html` with them inline. Returns the
/// page's path.
pub fn write_report(dir: &Path, info: &ReportInfo) -> Result<PathBuf, ReportError> {
    let log = plot::read_log(&info.log).map_err(PlotError::from)?;
    if log.rows.is_empty() {
        return Err(PlotError::NoRows {
            path: info.log.clone(),
        }
        .into());
    }
    std::fs::create_dir_all(dir).map_err(|e| PlotError::Io {
        path: dir.to_path_buf(),
        source: e,
    })?;
    let figures = plot::render_all(&log, &info.log);
    for (file, svg) in &figures {
        let path = dir.join(file);
        std::fs::write(&path, svg).map_err(|e| PlotError::Io {
            path: path.clone(),
            source: e,
        })?;
    }
    let html = render_html(info, &log, &figures);
    let page = dir.join(REPORT_FILE);
    std::fs::write(&page, html).map_err(|e| ReportError::Io {
        path: page.clone(),
        source: e,
    })?;
    Ok(page)
}

/// The page's text: `figures` are `(file name, SVG text)` as from
/// [`plot::render_all`]; `log` supplies the counts in the opening line.
pub fn render_html(info: &ReportInfo, log: &FleetLog, figures: &[(&str, String)]) -> String {
    let mut h = String::with_capacity(1 << 20);
    let title = escape(&info.title);
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html xmlns=\"http://www.w3.org/1999/xhtml\" lang=\"en\">\n<head>\n\
         <meta charset=\"utf-8\"/>\n<title>{title}</title>\n<style>\n{CSS}</style>\n</head>\n<body>\n\
         <h1>{title}</h1>\n"
    );
    let (first, last) = (
        log.steps.first().map_or(0, |s| s.step),
        log.steps.last().map_or(0, |s| s.step),
    );
    let (t0, t1) = (
        log.steps.first().map_or(0.0, |s| s.t),
        log.steps.last().map_or(0.0, |s| s.t),
    );
    let _ = writeln!(
        h,
        "<p class=\"source\">Log <code>{}</code>: {} agents, {} rows, steps {first}-{last}, t = {t0:.1}-{t1:.1} s. \
         Positions in the fleet frame (local NED metres); figures show altitude up-positive (alt = -d).</p>",
        escape(&info.log.display().to_string()),
        log.agents.len(),
        log.rows.len(),
    );
    table(
        &mut h,
        "summary",
        "Summary",
        ("quantity", "value"),
        &info.summary,
    );
    table(
        &mut h,
        "parameters",
        "Parameters",
        ("parameter", "value"),
        &info.parameters,
    );
    h.push_str("<h2>Figures</h2>\n");
    for (file, svg) in figures {
        let stem = file.trim_end_matches(".svg");
        let caption = CAPTIONS
            .iter()
            .find(|(f, _)| f == file)
            .map_or("", |(_, c)| c);
        let _ = writeln!(h, "<figure id=\"fig-{}\">", escape(stem));
        h.push_str(svg.trim_end());
        let _ = writeln!(
            h,
            "\n<figcaption>{} (<a href=\"{}\">{}</a>)</figcaption>\n</figure>",
            escape(caption),
            escape(file),
            escape(file)
        );
    }
    h.push_str("</body>\n</html>\n");
    h
}

fn table(
    h: &mut String,
    class: &str,
    heading: &str,
    cols: (&str, &str),
    rows: &[(String, String)],
) {
    let _ = writeln!(h, "<h2>{heading}</h2>");
    if rows.is_empty() {
        let _ = writeln!(h, "<p class=\"{class} empty\">(none given)</p>");
        return;
    }
    let _ = writeln!(
        h,
        "<table class=\"{class}\">\n<thead><tr><th>{}</th><th>{}</th></tr></thead>\n<tbody>",
        cols.0, cols.1
    );
    for (k, v) in rows {
        let _ = writeln!(h, "<tr><td>{}</td><td>{}</td></tr>", escape(k), escape(v));
    }
    h.push_str("</tbody>\n</table>\n");
}

const CSS: &str = "body { font-family: sans-serif; color: #222; max-width: 1500px; margin: 1.5em auto; padding: 0 1em; }
table { border-collapse: collapse; margin-bottom: 1em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.75em; text-align: left; }
th { background: #f3f3f3; }
td:last-child { font-family: monospace; }
figure { margin: 1.5em 0; }
figure svg { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #555; font-size: 0.9em; max-width: 60em; }
code { background: #f3f3f3; padding: 0 0.2em; }
";
