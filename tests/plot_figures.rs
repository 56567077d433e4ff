//! `formationd plot`: the figures drawn from a synthetic log hold what they
//! claim (axes with labels, one trace per agent, lines that start and end
//! where agents join and leave, the band's lines and ellipses with the right
//! shape), stay small, are deterministic, and bad logs give errors that name
//! the line and the reason.
#![allow(clippy::unwrap_used)]

#[path = "plot_synthetic/generator.rs"]
mod generator;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use formationd::plot::{self, FADE_STEPS, FIGURES};
use generator::Presence;
use roxmltree::{Document, Node};

/// A scratch directory under the system temp dir, removed when dropped.
struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn scratch(name: &str) -> Scratch {
    let dir = std::env::temp_dir()
        .join(format!("formationd-plot-{}", std::process::id()))
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

fn has_class(n: &Node, class: &str) -> bool {
    n.attribute("class")
        .is_some_and(|c| c.split_whitespace().any(|w| w == class))
}

fn elements<'a>(doc: &'a Document, tag: &str, class: &str) -> Vec<Node<'a, 'a>> {
    doc.descendants()
        .filter(|n| n.is_element() && n.tag_name().name() == tag && has_class(n, class))
        .collect()
}

fn points(n: &Node) -> Vec<(f64, f64)> {
    n.attribute("points")
        .unwrap()
        .split_whitespace()
        .map(|p| {
            let (x, y) = p.split_once(',').unwrap();
            (x.parse().unwrap(), y.parse().unwrap())
        })
        .collect()
}

fn num(n: &Node, attr: &str) -> f64 {
    n.attribute(attr).unwrap().parse().unwrap()
}

fn texts(doc: &Document, class: &str) -> Vec<String> {
    elements(doc, "text", class)
        .iter()
        .map(|n| n.text().unwrap_or("").to_string())
        .collect()
}

/// The plot area rectangle of a (single-panel) figure: (left, top, width, height).
fn plot_area(doc: &Document) -> (f64, f64, f64, f64) {
    let r = elements(doc, "rect", "plot-area")[0];
    (
        num(&r, "x"),
        num(&r, "y"),
        num(&r, "width"),
        num(&r, "height"),
    )
}

const AGENTS: usize = 6;
const STEPS: u64 = 2000;

struct Plotted {
    _dir: Scratch,
    svgs: BTreeMap<&'static str, String>,
    ids: Vec<u32>,
}

fn plotted(name: &str, n: usize, steps: u64) -> Plotted {
    let dir = scratch(name);
    let log = dir.join("run.csv");
    generator::write_log(&log, n, steps);
    let written = plot::plot_log(&log, &dir).unwrap();
    assert_eq!(
        written,
        FIGURES.iter().map(|f| dir.join(f)).collect::<Vec<_>>()
    );
    let svgs = FIGURES
        .iter()
        .map(|f| (*f, std::fs::read_to_string(dir.join(f)).unwrap()))
        .collect();
    let mut ids: Vec<u32> = generator::agents(n).iter().map(|a| a.0).collect();
    ids.sort_unstable();
    Plotted {
        _dir: dir,
        svgs,
        ids,
    }
}

fn agent_ids(nodes: &[Node]) -> BTreeSet<u32> {
    nodes
        .iter()
        .filter_map(|n| n.attribute("data-agent"))
        .map(|a| a.parse().unwrap())
        .collect()
}

#[test]
fn formation_has_three_labelled_views_band_ellipses_and_every_agent() {
    let p = plotted("formation", AGENTS, STEPS);
    let doc = Document::parse(&p.svgs["formation.svg"]).unwrap();
    let panels = elements(&doc, "g", "panel");
    let views: Vec<&str> = panels
        .iter()
        .map(|n| n.attribute("data-view").unwrap())
        .collect();
    assert_eq!(views, ["top", "side", "front"]);
    let labels_of = |panel: &Node| -> Vec<String> {
        panel
            .descendants()
            .filter(|n| has_class(n, "axis-label"))
            .map(|n| n.text().unwrap().to_string())
            .collect()
    };
    assert_eq!(labels_of(&panels[0]), ["east (m)", "north (m)"]);
    assert_eq!(labels_of(&panels[1]), ["north (m)", "alt (m, up)"]);
    assert_eq!(labels_of(&panels[2]), ["east (m)", "alt (m, up)"]);

    // rx / ry of each view's ellipses: top (r/gamma) / r, side r / (r/lambda),
    // front (r/gamma) / (r/lambda).
    let (g, l) = (generator::GAMMA, generator::LAMBDA);
    let want_ratio = [1.0 / g, l, l / g];
    for (panel, want) in panels.iter().zip(want_ratio) {
        let ell = |class: &str| -> Node {
            let found: Vec<Node> = panel
                .descendants()
                .filter(|n| n.tag_name().name() == "ellipse" && has_class(n, class))
                .collect();
            assert_eq!(found.len(), 1, "one {class} ellipse per view");
            found[0]
        };
        let (inner, outer) = (ell("r_in"), ell("r_out"));
        ell("r_star");
        for e in [inner, outer] {
            let ratio = num(&e, "rx") / num(&e, "ry");
            assert!((ratio - want).abs() < 0.01, "rx/ry {ratio}, want {want}");
            assert!(has_class(&e, "band"));
        }
        // Same centre, sizes in the ratio r_out / r_in.
        assert_eq!(inner.attribute("cx"), outer.attribute("cx"));
        assert_eq!(inner.attribute("cy"), outer.attribute("cy"));
        let size = num(&outer, "rx") / num(&inner, "rx");
        let want = generator::R_OUT / generator::R_IN;
        assert!((size - want).abs() < 0.01, "{size} vs {want}");

        // One group with trajectories per agent, starts and end markers.
        let trajectories: Vec<Node> = panel
            .descendants()
            .filter(|n| n.tag_name().name() == "polyline" && has_class(n, "trajectory"))
            .collect();
        assert_eq!(
            agent_ids(&trajectories).into_iter().collect::<Vec<_>>(),
            p.ids
        );
        let finals: Vec<Node> = panel
            .descendants()
            .filter(|n| has_class(n, "final"))
            .collect();
        let left: Vec<Node> = panel
            .descendants()
            .filter(|n| has_class(n, "left"))
            .collect();
        let starts: Vec<Node> = panel
            .descendants()
            .filter(|n| has_class(n, "start"))
            .collect();
        assert_eq!(starts.len(), AGENTS);
        let leaver = generator::agents(AGENTS)
            .into_iter()
            .find(|a| matches!(a.1, Presence::LeavesAt(_)))
            .unwrap()
            .0;
        assert_eq!(agent_ids(&left), BTreeSet::from([leaver]));
        assert_eq!(finals.len(), AGENTS - 1);
        assert!(!agent_ids(&finals).contains(&leaver));
    }
}

#[test]
fn trajectories_fade_older_lighter_and_late_joiners_start_late() {
    let p = plotted("fade", AGENTS, STEPS);
    let doc = Document::parse(&p.svgs["formation.svg"]).unwrap();
    let top = elements(&doc, "g", "panel")[0];
    let agents = generator::agents(AGENTS);
    for (id, presence) in agents {
        let pieces: Vec<Node> = top
            .descendants()
            .filter(|n| {
                has_class(n, "trajectory") && n.attribute("data-agent") == Some(&id.to_string())
            })
            .collect();
        let opacities: Vec<f64> = pieces.iter().map(|n| num(n, "stroke-opacity")).collect();
        // Pieces of one run join end to start; only a gap in the log breaks the path.
        let breaks = pieces
            .windows(2)
            .filter(|w| points(&w[0]).last() != points(&w[1]).first())
            .count();
        let want_breaks = usize::from(matches!(presence, Presence::Gap(..)));
        assert_eq!(breaks, want_breaks, "agent {id}");
        assert!(
            opacities.windows(2).all(|w| w[0] <= w[1]),
            "agent {id}: opacity rises with time: {opacities:?}"
        );
        // First and last shades are those of the first and last logged times.
        let (first, last) = match presence {
            Presence::Always | Presence::Gap(..) => (0.0, 1.0),
            Presence::JoinsAt(a) => (a, 1.0),
            Presence::LeavesAt(b) => (0.0, b),
        };
        let shade = |f: f64| plot::fade_opacity(plot::fade_class(f));
        assert!(
            (opacities[0] - shade(first)).abs() < 0.006,
            "agent {id}: {opacities:?}"
        );
        assert!(
            (opacities.last().unwrap() - shade(last)).abs() < 0.006,
            "agent {id}: {opacities:?}"
        );
        if presence == Presence::Always {
            assert_eq!(opacities.len(), FADE_STEPS, "agent {id}");
        }
    }
}

#[test]
fn distance_has_a_trace_per_agent_and_the_band_lines() {
    let p = plotted("distance", AGENTS, STEPS);
    let doc = Document::parse(&p.svgs["distance.svg"]).unwrap();
    assert_eq!(
        texts(&doc, "axis-label"),
        ["time t (s)", "weighted distance r (m)"]
    );
    let traces = elements(&doc, "polyline", "trace");
    assert_eq!(agent_ids(&traces).into_iter().collect::<Vec<_>>(), p.ids);
    let legend = elements(&doc, "g", "legend-entry");
    assert_eq!(agent_ids(&legend).into_iter().collect::<Vec<_>>(), p.ids);

    let (left, top, width, height) = plot_area(&doc);
    let (right, bottom) = (left + width, top + height);
    // The band: three horizontal lines across the plot, r_in below r_star below r_out.
    let band_y = |class: &str| -> f64 {
        let lines: Vec<Node> = elements(&doc, "polyline", class);
        assert_eq!(lines.len(), 1, "{class}");
        assert!(has_class(&lines[0], "band"));
        let pts = points(&lines[0]);
        assert!(pts.iter().all(|q| q.1 == pts[0].1), "{class} is horizontal");
        assert!((pts[0].0 - left).abs() < 1.0 && (pts.last().unwrap().0 - right).abs() < 1.0);
        pts[0].1
    };
    let (y_in, y_star, y_out) = (band_y("r_in"), band_y("r_star"), band_y("r_out"));
    assert!(y_in > y_star && y_star > y_out, "{y_in} {y_star} {y_out}");
    // Band pixel heights match the values: the y axis starts at 0.
    let per_m = (bottom - y_star) / generator::R_STAR;
    assert!(((bottom - y_in) / per_m - generator::R_IN).abs() < 0.5);

    // Lines start and end with their agents, and break across gaps.
    for (id, presence) in generator::agents(AGENTS) {
        let mine: Vec<Vec<(f64, f64)>> = traces
            .iter()
            .filter(|n| n.attribute("data-agent") == Some(&id.to_string()))
            .map(points)
            .collect();
        let first_x = mine[0][0].0;
        let last_x = mine.last().unwrap().last().unwrap().0;
        let frac = |x: f64| (x - left) / width;
        match presence {
            Presence::Always => {
                assert_eq!(mine.len(), 1);
                assert!(frac(first_x) < 0.01 && frac(last_x) > 0.99);
            }
            Presence::JoinsAt(a) => {
                assert_eq!(mine.len(), 1);
                assert!(
                    (frac(first_x) - a).abs() < 0.01,
                    "joins at {}",
                    frac(first_x)
                );
                assert!(frac(last_x) > 0.99);
            }
            Presence::LeavesAt(b) => {
                assert_eq!(mine.len(), 1);
                assert!(
                    (frac(last_x) - b).abs() < 0.01,
                    "leaves at {}",
                    frac(last_x)
                );
            }
            Presence::Gap(a, b) => {
                assert_eq!(mine.len(), 2, "no line across the gap");
                assert!((frac(mine[0].last().unwrap().0) - a).abs() < 0.01);
                assert!((frac(mine[1][0].0) - b).abs() < 0.01);
            }
        }
        // Every agent ends in the band: its last point lies between r_in and r_out.
        let y_end = mine.last().unwrap().last().unwrap().1;
        if presence != Presence::LeavesAt(0.7) {
            assert!(y_end <= y_in + 1.0 && y_end >= y_out - 1.0, "agent {id}");
        }
    }
}

#[test]
fn pairs_draw_every_coexisting_pair_with_dr_avoid_and_r_spacing() {
    let p = plotted("pairs", AGENTS, STEPS);
    let doc = Document::parse(&p.svgs["pairs.svg"]).unwrap();
    assert_eq!(
        texts(&doc, "axis-label"),
        ["time t (s)", "pair distance (m)"]
    );
    // Pairs that were ever logged in the same step.
    let agents = generator::agents(AGENTS);
    let mut want = BTreeSet::new();
    for s in 0..STEPS {
        let here: Vec<u32> = agents
            .iter()
            .filter(|a| generator::present(a.1, s, STEPS))
            .map(|a| a.0)
            .collect();
        for (k, a) in here.iter().enumerate() {
            for b in &here[k + 1..] {
                want.insert(format!("{}-{}", a.min(b), a.max(b)));
            }
        }
    }
    let got: BTreeSet<String> = elements(&doc, "polyline", "trace")
        .iter()
        .map(|n| n.attribute("data-pair").unwrap().to_string())
        .collect();
    assert_eq!(got, want);
    // 15 pairs, 10 colours: no two pairs share both colour and dash pattern.
    let styles: BTreeMap<String, (String, String)> = elements(&doc, "polyline", "trace")
        .iter()
        .map(|n| {
            let style = (
                n.attribute("stroke").unwrap().to_string(),
                n.attribute("stroke-dasharray").unwrap_or("").to_string(),
            );
            (n.attribute("data-pair").unwrap().to_string(), style)
        })
        .collect();
    let distinct: BTreeSet<&(String, String)> = styles.values().collect();
    assert_eq!(distinct.len(), styles.len(), "{styles:?}");
    assert_eq!(elements(&doc, "polyline", "dr_avoid").len(), 1);
    // r_spacing changes from 95 to 90 halfway: a step, so four points.
    let spacing = elements(&doc, "polyline", "r_spacing");
    assert_eq!(spacing.len(), 1);
    let pts = points(&spacing[0]);
    assert_eq!(pts.len(), 4);
    assert!(pts[2].1 > pts[1].1, "r_spacing drops (pixel y grows)");
    let heading = texts(&doc, "heading").join("");
    assert!(heading.contains("closest approach"), "{heading}");
}

#[test]
fn large_teams_plot_nearest_neighbour_per_agent() {
    let p = plotted("nearest", 30, 300);
    let doc = Document::parse(&p.svgs["pairs.svg"]).unwrap();
    assert_eq!(
        texts(&doc, "axis-label"),
        ["time t (s)", "nearest-neighbour distance (m)"]
    );
    let traces = elements(&doc, "polyline", "trace");
    assert!(traces.iter().all(|n| n.attribute("data-pair").is_none()));
    assert_eq!(agent_ids(&traces).into_iter().collect::<Vec<_>>(), p.ids);
    // 30 agents + 2 reference lines do not fit a 24-row legend: the two lines
    // and 21 agents are listed, the other 9 agents summarised.
    let entries = elements(&doc, "g", "legend-entry");
    assert_eq!(entries.len(), 23);
    assert_eq!(agent_ids(&entries).len(), 21);
    assert_eq!(texts(&doc, "legend-more"), ["... and 9 more"]);
}

#[test]
fn speed_has_a_trace_per_agent_with_units() {
    let p = plotted("speed", AGENTS, STEPS);
    let doc = Document::parse(&p.svgs["speed.svg"]).unwrap();
    assert_eq!(
        texts(&doc, "axis-label"),
        ["time t (s)", "commanded speed |v| (m/s)"]
    );
    let traces = elements(&doc, "polyline", "trace");
    assert_eq!(agent_ids(&traces).into_iter().collect::<Vec<_>>(), p.ids);
    // Speeds decay towards zero: every trace ends lower (larger pixel y) than it starts.
    for t in &traces {
        let pts = points(t);
        assert!(pts.last().unwrap().1 > pts[0].1);
    }
    assert!(texts(&doc, "tick-label").len() >= 6, "ticks with values");
}

#[test]
fn long_runs_are_decimated_and_output_is_deterministic() {
    let steps = 10_000;
    let a = plotted("long-a", AGENTS, steps);
    let b = plotted("long-b", AGENTS, steps);
    for f in FIGURES {
        assert_eq!(a.svgs[f], b.svgs[f], "{f} is byte-identical");
        assert!(
            a.svgs[f].len() < 2_000_000,
            "{f}: {} bytes",
            a.svgs[f].len()
        );
    }
    let doc = Document::parse(&a.svgs["distance.svg"]).unwrap();
    let (_, _, width, _) = plot_area(&doc);
    for t in elements(&doc, "polyline", "trace") {
        // At most 4 points per half-pixel column, far fewer than 10000 samples.
        assert!(points(&t).len() as f64 <= 8.0 * width + 8.0);
    }
}

fn run_plot(log: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_formationd"))
        .arg("plot")
        .arg(log)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn cli_writes_the_four_figures() {
    let dir = scratch("cli");
    let log = dir.join("cli.csv");
    generator::write_log(&log, 4, 200);
    let out = dir.join("figs");
    let o = run_plot(&log, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let listed: Vec<String> = String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    let want: Vec<String> = FIGURES
        .iter()
        .map(|f| out.join(f).display().to_string())
        .collect();
    assert_eq!(listed, want);
    for f in FIGURES {
        Document::parse(&std::fs::read_to_string(out.join(f)).unwrap()).unwrap();
    }
}

#[test]
fn malformed_csv_names_file_line_column_and_reason() {
    let dir = scratch("bad");
    let log = dir.join("bad.csv");
    generator::write_log(&log, 3, 10);
    let mut text = std::fs::read_to_string(&log).unwrap();
    // Line 6 (header + 4 rows before it): break its `vd` field.
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut fields: Vec<&str> = lines[5].split(',').collect();
    fields[8] = "fast";
    lines[5] = fields.join(",");
    text = lines.join("\n") + "\n";
    std::fs::write(&log, &text).unwrap();

    let err = plot::plot_log(&log, &dir.join("figs"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bad.csv:6: column `vd`: `fast` is not a number"),
        "{err}"
    );

    let o = run_plot(&log, &dir.join("figs"));
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("bad.csv:6: column `vd`: `fast` is not a number"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");

    // A header without a column.
    let hdr = dir.join("hdr.csv");
    std::fs::write(
        &hdr,
        "step,t,id,n,e,d,vn,ve,vd,cn,ce,cd,r,r_spacing,r_star,r_in,r_out,gamma,lambda\n",
    )
    .unwrap();
    let err = plot::plot_log(&hdr, &dir).unwrap_err().to_string();
    assert!(
        err.contains("hdr.csv:1: bad header: missing column `dr_avoid`"),
        "{err}"
    );

    // A header and no rows: nothing to plot, said so.
    let empty = dir.join("empty.csv");
    std::fs::write(&empty, format!("{}\n", formationd::log::LOG_HEADER)).unwrap();
    let err = plot::plot_log(&empty, &dir).unwrap_err().to_string();
    assert!(err.contains("empty.csv: the log has no data rows"), "{err}");

    // A missing file.
    let o = run_plot(&dir.join("nope.csv"), &dir);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope.csv"));
}

/// Writes the 10-agent x 10000-step log used to measure `formationd plot`
/// (see the README): `cargo test --release --test plot_figures -- --ignored`.
#[test]
#[ignore = "writes target/plot-timing/big.csv for timing by hand"]
fn write_timing_log() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/plot-timing");
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("big.csv");
    generator::write_log(&log, 10, 10_000);
    let fleet = plot::read_log(&log).unwrap();
    assert_eq!(fleet.agents.len(), 10);
    assert!(fleet.rows.len() > 90_000);
}

mod arbitrary_logs {
    //! Any well-formed log, however odd (one agent, one step, agents that
    //! flicker in and out, a centre far away, all agents at one point), gives
    //! four well-formed SVG documents with a trace per agent and no panic.
    use super::*;
    use formationd::log::{FleetLog, LogRow};
    use proptest::prelude::*;

    fn row(step: u64, id: u32, pos: [f64; 3], v: f64) -> LogRow {
        LogRow {
            step,
            t: step as f64 * 0.05,
            id,
            pos,
            vel: [v, 0.0, -v],
            centre: [0.0, 0.0, -50.0],
            r: (pos[0] * pos[0] + pos[1] * pos[1]).sqrt(),
            r_spacing: 12.0,
            r_star: 10.0,
            r_in: 9.0,
            r_out: 11.0,
            gamma: 1.5,
            lambda: 2.0,
            dr_avoid: 2.0,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn figures_are_well_formed(
            steps in 1u64..40,
            // Per agent: id, presence bit pattern over steps, start position, speed.
            agents in prop::collection::vec(
                (0u32..1000, any::<u64>(), prop::array::uniform3(-1e4f64..1e4), 0f64..10.0),
                1..9,
            ),
            same_point in any::<bool>(),
        ) {
            let mut rows = Vec::new();
            for s in 0..steps {
                let mut seen = BTreeSet::new();
                for (id, mask, p0, v) in &agents {
                    if mask >> (s % 64) & 1 == 0 || !seen.insert(*id) {
                        continue;
                    }
                    let pos = if same_point { [1.0, 2.0, -3.0] } else { [p0[0] + s as f64, p0[1], p0[2]] };
                    rows.push(row(s, *id, pos, *v));
                }
            }
            prop_assume!(!rows.is_empty());
            let log = FleetLog::from_rows(rows);
            for (file, svg) in plot::render_all(&log, Path::new("prop.csv")) {
                let doc = Document::parse(&svg).map_err(|e| TestCaseError::fail(format!("{file}: {e}")))?;
                for n in doc.descendants().filter(|n| n.has_attribute("points")) {
                    let ok = points(&n).iter().all(|p| p.0.is_finite() && p.1.is_finite());
                    prop_assert!(ok, "{file}: finite points");
                }
                if file != "pairs.svg" {
                    // Every agent is drawn (a line, or a dot for a one-step run).
                    let drawn: BTreeSet<u32> = doc
                        .descendants()
                        .filter(|n| has_class(n, "trace") || has_class(n, "final") || has_class(n, "left"))
                        .filter_map(|n| n.attribute("data-agent"))
                        .map(|a| a.parse().unwrap())
                        .collect();
                    let want: BTreeSet<u32> = log.agents.keys().copied().collect();
                    prop_assert_eq!(drawn, want, "{}", file);
                }
            }
        }
    }
}
