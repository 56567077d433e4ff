//! The reference scenarios of SPEC section 2 (thesis chapter 4), each run in
//! both dispersion modes, asserting what that section says each row shows.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use formationd::config::{CentreMotion, Config};
use formationd::field::Dispersion;
use formationd::simulate::{run, SimOptions, Summary};

fn load(name: &str) -> Config {
    Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/thesis")
            .join(name),
    )
    .unwrap()
}

fn sim(config: &Config, mode: Dispersion) -> Summary {
    run(
        config,
        &SimOptions {
            dispersion: Some(mode),
        },
        None,
        |_, _| {},
    )
    .unwrap()
}

fn with_seed(mut c: Config, seed: u64) -> Config {
    c.simulate.as_mut().unwrap().seed = seed;
    c
}

/// Surface mode ends formed, at most 1e-6 r_star outside the band, and no
/// pair closer than dr_avoid after step 500.
fn assert_surface_row(name: &str, s: &Summary) {
    assert!(
        s.formed_at_end,
        "{name}: not formed at the end\n{}",
        s.render()
    );
    assert_eq!(s.in_band, s.agents, "{name}\n{}", s.render());
    assert!(
        s.final_excursion <= 1e-6 * s.r_star,
        "{name}: excursion {}\n{}",
        s.final_excursion,
        s.render()
    );
    assert_eq!(s.close_pairs_after_500, 0, "{name}\n{}", s.render());
}

/// Thesis mode ends with excursion below 0.12 r_star and the pair property.
fn assert_thesis_row(name: &str, s: &Summary) {
    assert!(
        s.final_excursion < 0.12 * s.r_star,
        "{name}: excursion {}\n{}",
        s.final_excursion,
        s.render()
    );
    assert_eq!(s.close_pairs_after_500, 0, "{name}\n{}", s.render());
}

fn static_row(name: &str) {
    for seed in [1, 2] {
        let c = with_seed(load(name), seed);
        assert_surface_row(name, &sim(&c, Dispersion::Surface));
        assert_thesis_row(name, &sim(&c, Dispersion::Thesis));
    }
}

#[test]
fn row_4_1_1_prolate() {
    static_row("prolate.toml");
}

#[test]
fn row_4_1_1_planar_ellipse_north_held() {
    static_row("planar-north.toml");
}

#[test]
fn row_4_1_1_planar_ellipse_east_held() {
    static_row("planar-east.toml");
}

#[test]
fn row_4_1_1_planar_ellipse_down_held() {
    static_row("planar-down.toml");
}

#[test]
fn row_4_1_2_oblate_spreads_to_r_spacing() {
    static_row("oblate.toml");
    let c = load("oblate.toml");
    for mode in [Dispersion::Surface, Dispersion::Thesis] {
        let s = sim(&c, mode);
        let tol = 0.01 * s.r_star;
        let min = s.min_pair_final.unwrap();
        assert!(
            min >= s.r_spacing - tol,
            "{mode:?}: closest pair {min} < r_spacing - tol\n{}",
            s.render()
        );
    }
}

#[test]
fn row_4_1_3_sphere() {
    static_row("sphere.toml");
}

#[test]
fn row_4_1_4_agent_added() {
    static_row("addition.toml");
    let s = sim(&load("addition.toml"), Dispersion::Surface);
    assert_eq!(s.agents, 5);
    // It had formed with four before the fifth came.
    assert!(s.first_formed.unwrap() < 1000, "{}", s.render());
    assert!(s.formed_from.unwrap() > 1000, "{}", s.render());
}

#[test]
fn row_4_1_5_agent_leaves() {
    static_row("departure.toml");
    let s = sim(&load("departure.toml"), Dispersion::Surface);
    assert_eq!(s.agents, 4);
    assert_eq!(s.r_spacing, 120.0);
}

fn moving(speed: f64, feedforward: bool) -> Config {
    let mut c = load("moving.toml");
    c.centre.feedforward = feedforward;
    if let CentreMotion::Waypoints { speed: s, .. } = &mut c.centre.motion {
        *s = speed;
    }
    c
}

#[test]
fn row_4_2_moving_sphere_stays_in_the_band_with_feedforward() {
    for speed in [0.1, 0.5] {
        let c = moving(speed, true);
        let s = sim(&c, Dispersion::Surface);
        assert_surface_row("moving", &s);
        let tol = 0.01 * s.r_star;
        // In the band (with tolerance) at every step of the motion.
        let during = s.excursion_after_formed.unwrap();
        assert!(
            during <= tol,
            "speed {speed}: {during} outside the band during the motion\n{}",
            s.render()
        );
        assert_thesis_row("moving", &sim(&c, Dispersion::Thesis));
    }
}

#[test]
fn row_4_2_moving_sphere_lags_without_feedforward() {
    for speed in [0.1, 0.5] {
        let on = sim(&moving(speed, true), Dispersion::Surface);
        let off = sim(&moving(speed, false), Dispersion::Surface);
        let lag_on = on.excursion_after_formed.unwrap();
        let lag_off = off.excursion_after_formed.unwrap();
        println!(
            "moving row, centre speed {speed}/step: largest excursion during the motion {lag_off:.3} without feedforward, {lag_on:.3} with it"
        );
        assert!(lag_off > lag_on, "speed {speed}: {lag_off} <= {lag_on}");
        // The formation still ends formed once the centre stops.
        assert!(off.formed_at_end, "{}", off.render());
    }
}

#[test]
fn same_config_and_seed_give_byte_identical_logs() {
    let c = load("addition.toml");
    let mut a = Vec::new();
    let mut b = Vec::new();
    let opts = SimOptions::default();
    let sa = run(&c, &opts, Some(&mut a), |_, _| {}).unwrap();
    let sb = run(&c, &opts, Some(&mut b), |_, _| {}).unwrap();
    assert_eq!(sa, sb);
    assert!(a == b, "logs differ");
    let other = with_seed(c, 9);
    let mut d = Vec::new();
    run(&other, &opts, Some(&mut d), |_, _| {}).unwrap();
    assert!(a != d, "a different seed should give a different log");
}
