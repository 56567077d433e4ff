//! The HTML report: one self-contained page with the parameters, the summary
//! and every figure inline, that loads nothing from anywhere.
#![allow(clippy::unwrap_used)]

#[path = "plot_synthetic/generator.rs"]
mod generator;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use formationd::plot::FIGURES;
use formationd::report::{write_report, ReportInfo, REPORT_FILE};
use roxmltree::{Document, Node, ParsingOptions};

const SVG_NS: &str = "http://www.w3.org/2000/svg";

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
        .join(format!("formationd-report-{}", std::process::id()))
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    Scratch(dir)
}

fn info(log: PathBuf) -> ReportInfo {
    ReportInfo {
        title: "simulate sphere.toml <seed 7>".into(),
        parameters: vec![
            ("r_star".into(), "80 m".into()),
            ("gamma".into(), "1".into()),
            ("lambda".into(), "0.7".into()),
            ("dispersion".into(), "surface & thesis < compare".into()),
        ],
        summary: vec![
            ("formed at".into(), "412 s".into()),
            ("closest pair".into(), "17.8 m".into()),
        ],
        log,
    }
}

fn parse(text: &str) -> Document<'_> {
    let opts = ParsingOptions {
        allow_dtd: true,
        ..ParsingOptions::default()
    };
    Document::parse_with_options(text, opts).unwrap()
}

fn table_rows(doc: &Document, class: &str) -> Vec<(String, String)> {
    let table = doc
        .descendants()
        .find(|n| n.tag_name().name() == "table" && n.attribute("class") == Some(class))
        .unwrap();
    table
        .descendants()
        .filter(|n| n.tag_name().name() == "tr")
        .filter_map(|tr| {
            let cells: Vec<Node> = tr
                .children()
                .filter(|c| c.tag_name().name() == "td")
                .collect();
            (cells.len() == 2).then(|| {
                (
                    cells[0].text().unwrap().to_string(),
                    cells[1].text().unwrap().to_string(),
                )
            })
        })
        .collect()
}

#[test]
fn report_inlines_every_figure_and_lists_parameters_and_summary() {
    let dir = scratch("full");
    let log = dir.join("run.csv");
    generator::write_log(&log, 5, 500);
    let info = info(log);
    let page = write_report(&dir.join("report"), &info).unwrap();
    assert_eq!(page, dir.join("report").join(REPORT_FILE));
    let html = std::fs::read_to_string(&page).unwrap();
    let doc = parse(&html);

    let title = doc
        .descendants()
        .find(|n| n.tag_name().name() == "title")
        .unwrap();
    assert_eq!(title.text(), Some("simulate sphere.toml <seed 7>"));

    // Every figure is inline, as an SVG element, and is also written beside the page.
    let svgs: Vec<Node> = doc
        .descendants()
        .filter(|n| n.tag_name().name() == "svg" && n.tag_name().namespace() == Some(SVG_NS))
        .collect();
    assert_eq!(svgs.len(), FIGURES.len());
    for (svg, file) in svgs.iter().zip(FIGURES) {
        let stem = file.trim_end_matches(".svg");
        assert!(svg.attribute("class").unwrap().contains(stem));
        assert_eq!(
            svg.parent().unwrap().attribute("id"),
            Some(&*format!("fig-{stem}"))
        );
        assert!(svg.descendants().any(|n| n.tag_name().name() == "polyline"));
        let standalone = std::fs::read_to_string(dir.join("report").join(file)).unwrap();
        assert!(
            html.contains(standalone.trim_end()),
            "{file} inlined verbatim"
        );
    }

    assert_eq!(table_rows(&doc, "parameters"), info.parameters);
    assert_eq!(table_rows(&doc, "summary"), info.summary);
}

#[test]
fn report_loads_nothing_from_outside_and_its_ids_are_unique() {
    let dir = scratch("offline");
    let log = dir.join("run.csv");
    generator::write_log(&log, 4, 300);
    let page = write_report(&dir, &info(log)).unwrap();
    let html = std::fs::read_to_string(page).unwrap();
    let doc = parse(&html);
    let mut ids = BTreeSet::new();
    for n in doc.descendants().filter(|n| n.is_element()) {
        let tag = n.tag_name().name();
        assert!(
            !["script", "link", "img", "iframe", "object", "embed"].contains(&tag),
            "{tag}"
        );
        for a in n.attributes() {
            assert!(a.name() != "src", "no src attributes");
            if a.name() == "href" {
                // Only the figure files beside the page.
                assert!(FIGURES.contains(&a.value()), "href {}", a.value());
            }
            if a.name() == "id" {
                assert!(
                    ids.insert(a.value().to_string()),
                    "duplicate id {}",
                    a.value()
                );
            }
            assert!(!a.value().contains("url(http"), "{}", a.value());
        }
    }
    // Every clip-path reference resolves to an id on the page.
    for n in doc.descendants() {
        if let Some(clip) = n.attribute("clip-path") {
            let id = clip.trim_start_matches("url(#").trim_end_matches(')');
            assert!(ids.contains(id), "{clip}");
        }
    }
    let style = doc
        .descendants()
        .find(|n| n.tag_name().name() == "style")
        .unwrap();
    assert!(!style.text().unwrap().contains("@import"));
    assert!(!style.text().unwrap().contains("url("));
}

#[test]
fn report_of_a_malformed_log_names_line_and_reason() {
    let dir = scratch("bad");
    let log = dir.join("broken.csv");
    generator::write_log(&log, 3, 5);
    let text = std::fs::read_to_string(&log).unwrap();
    // Drop the last field of line 3.
    let lines: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(k, l)| {
            if k == 2 {
                l.rsplit_once(',').unwrap().0.to_string()
            } else {
                l.to_string()
            }
        })
        .collect();
    std::fs::write(&log, lines.join("\n") + "\n").unwrap();
    let err = write_report(&dir.join("out"), &info(log))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("broken.csv:3: column `dr_avoid`: missing"),
        "{err}"
    );
    assert!(!dir.join("out").join(REPORT_FILE).exists());
}
