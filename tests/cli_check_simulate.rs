//! The `check` and `simulate` commands as a user runs them.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn formationd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_formationd"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("formationd-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn check_prints_the_derived_values() {
    let o = formationd(&["check", "config/thesis/sphere.toml"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains("shape: sphere with semi-axes north 80.000 m, east 80.000 m, down 80.000 m"),
        "{out}"
    );
    assert!(out.contains("band: r_in 75.000 .. r_out 85.000"), "{out}");
    assert!(out.contains("surface area: 80424.8 m^2"), "{out}");
    assert!(out.contains("N_max = 4096.0"), "{out}");
    assert!(
        out.contains("auto would give 89.680 m for the team of 10"),
        "{out}"
    );
}

#[test]
fn check_refuses_a_team_at_capacity_naming_both_numbers() {
    let dir = temp_dir("capacity");
    let f = dir.join("full.toml");
    std::fs::write(
        &f,
        "[formation]\nr_star = 80\ndr_in = 5\ndr_out = 5\ndr_avoid = 5\nr_spacing = 95\nv_max = 2\n[simulate]\nagents = 4096\n",
    )
    .unwrap();
    let o = formationd(&["check", f.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert!(err.contains("a team of 4096"), "{err}");
    assert!(err.contains("N_max = 4096.0"), "{err}");
    assert!(err.contains(f.to_str().unwrap()), "{err}");
}

#[test]
fn a_malformed_config_names_file_line_and_reason() {
    let dir = temp_dir("malformed");
    let f = dir.join("bad.toml");
    std::fs::write(&f, "[formation]\nr_star = \"eighty\"\n").unwrap();
    let o = formationd(&["check", f.to_str().unwrap()]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("bad.toml"), "{err}");
    assert!(err.contains("line 2"), "{err}");
    assert!(
        err.contains("r_star") || err.contains("invalid type"),
        "{err}"
    );
    let o = formationd(&["check", "does/not/exist.toml"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("does/not/exist.toml: cannot read"), "{err}");
}

#[test]
fn simulate_writes_the_log_and_a_summary() {
    let dir = temp_dir("simulate");
    let log = dir.join("log.csv");
    let o = formationd(&[
        "simulate",
        "config/thesis/oblate.toml",
        "--out",
        log.to_str().unwrap(),
        "--dispersion",
        "thesis",
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        out.contains("agents in the band at the end: 4 of 4"),
        "{out}"
    );
    assert!(
        out.contains("pairs within dr_avoid after step 500: none"),
        "{out}"
    );
    assert!(out.contains("formed from step"), "{out}");
    let csv = std::fs::read_to_string(&log).unwrap();
    let mut lines = csv.lines();
    assert!(lines
        .next()
        .unwrap()
        .starts_with("step,t,id,n,e,d,vn,ve,vd,cn,ce,cd,r,r_spacing"));
    // 4 agents x 10000 steps.
    assert_eq!(lines.count(), 40_000);
}

#[test]
fn simulate_exits_zero_when_the_formation_does_not_form() {
    // Too few steps to form: still a successful run, with an honest summary.
    let dir = temp_dir("notformed");
    let f = dir.join("short.toml");
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis/sphere.toml"),
    )
    .unwrap();
    std::fs::write(&f, base.replace("steps = 10000", "steps = 5")).unwrap();
    let o = formationd(&["simulate", f.to_str().unwrap()]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("did not stay formed to the end"), "{out}");
}
