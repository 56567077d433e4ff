//! The grid neighbour search gives the same bits as the naive sum
//! (SPEC section 0): for random fleets built to sit on the search's edge
//! cases (agents on cube borders, pairs exactly `dr_avoid`, `r_spacing` or
//! the reach apart, coincident agents, planar runs, non-finite positions,
//! obstacles of every radius), every agent's `Terms` from
//! `fleet_tick_grid`, a reused `FleetGrid` and `fleet_tick` are
//! bit-identical to `fleet_tick_naive`'s; and `NeighbourGrid::neighbours`
//! never misses an agent the field would feel.
#![allow(clippy::unwrap_used)]

use formationd::field::{
    fleet_tick, fleet_tick_grid, fleet_tick_naive, Axis, Dispersion, FieldParams, FleetGrid,
    NeighbourGrid, Obstacle, Shape, Terms, Vec3, GRID_MIN_AGENTS,
};
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::RngSeed;

/// How one agent (or obstacle) is placed.
#[derive(Debug, Clone)]
enum Place {
    /// Anywhere in a box a few reaches wide (coordinates in reaches).
    Box([f64; 3]),
    /// On the lattice of integer multiples of the reach.
    ReachLattice([i32; 3]),
    /// On the lattice of integer multiples of half the grid's actual cube
    /// side: cube borders and cube centres (where the search block flips).
    CellLattice([i32; 3]),
    /// At a chosen distance from an earlier agent.
    Offset {
        of: usize,
        axis: usize,
        negative: bool,
        which: u8,
    },
    /// NaN or infinite.
    NonFinite(u8),
    /// Far from the origin: around where the grid stops putting points in
    /// cubes (about 2^20 cubes out, so some are in cubes and some in its
    /// "far" list), or well beyond; coordinates of the offset in reaches.
    Far(u8, [f64; 3]),
}

fn place() -> impl Strategy<Value = Place> {
    let lattice = || prop::array::uniform3(-4i32..=4);
    prop_oneof![
        3 => prop::array::uniform3(-3.0f64..3.0).prop_map(Place::Box),
        2 => lattice().prop_map(Place::ReachLattice),
        2 => prop::array::uniform3(-8i32..=8).prop_map(Place::CellLattice),
        4 => (any::<usize>(), 0usize..3, any::<bool>(), 0u8..7).prop_map(|(of, axis, negative, which)| {
            Place::Offset { of, axis, negative, which }
        }),
        1 => (0u8..4).prop_map(Place::NonFinite),
        1 => (0u8..3, prop::array::uniform3(-3.0f64..3.0)).prop_map(|(k, o)| Place::Far(k, o)),
    ]
}

/// Parameters chosen so that distances land exactly on the thresholds.
#[derive(Debug, Clone)]
struct Case {
    dr_avoid: f64,
    r_spacing: f64,
    held: Option<Axis>,
    dispersion: Dispersion,
    feedforward: bool,
    avoid_priority: bool,
    centre: [f64; 3],
    c_dot: [f64; 3],
    id_gaps: Vec<u32>,
    agents: Vec<Place>,
    obstacles: Vec<(Place, u8, bool)>,
}

fn case() -> impl Strategy<Value = Case> {
    let dr_avoid = prop_oneof![
        Just(0.5),
        Just(1.0),
        Just(2.5),
        Just(3.0),
        Just(5.0),
        0.1f64..10.0
    ];
    (dr_avoid, 0u8..6, 0.0f64..4.0)
        .prop_flat_map(|(dr, spacing_kind, f)| {
            let r_spacing = match spacing_kind {
                0 => 1.5 * dr,
                1 => dr,
                2 => 0.0,
                3 => 0.5 * dr,
                4 => 3.0 * dr,
                _ => f * dr,
            };
            let held = prop_oneof![
                3 => Just(None),
                1 => Just(Some(Axis::North)),
                1 => Just(Some(Axis::East)),
                1 => Just(Some(Axis::Down)),
            ];
            let dispersion = prop_oneof![Just(Dispersion::Thesis), Just(Dispersion::Surface)];
            (
                Just(dr),
                Just(r_spacing),
                held,
                dispersion,
                any::<bool>(),
                any::<bool>(),
                prop::array::uniform3(-2i32..=2),
                prop::array::uniform3(-1.0f64..1.0),
                prop::collection::vec(1u32..4, 0..90),
                prop::collection::vec(place(), 0..90),
                prop::collection::vec((place(), 0u8..8, any::<bool>()), 0..20),
            )
        })
        .prop_map(
            |(
                dr_avoid,
                r_spacing,
                held,
                dispersion,
                feedforward,
                avoid_priority,
                centre,
                c_dot,
                id_gaps,
                agents,
                obstacles,
            )| Case {
                dr_avoid,
                r_spacing,
                held,
                dispersion,
                feedforward,
                avoid_priority,
                centre: centre.map(f64::from),
                c_dot,
                id_gaps,
                agents,
                obstacles,
            },
        )
}

fn params(c: &Case, r_star: f64) -> FieldParams {
    FieldParams {
        shape: Shape {
            r_star,
            gamma: 1.0,
            lambda: 0.8,
            dr_in: 0.5 * c.dr_avoid,
            dr_out: 0.5 * c.dr_avoid,
        },
        dr_avoid: c.dr_avoid,
        r_spacing: c.r_spacing,
        gain: 1.0,
        v_max: 2.0,
        dispersion: c.dispersion,
        feedforward: c.feedforward,
        avoid_priority: c.avoid_priority,
        held: c.held,
    }
}

/// Resolve places into positions: `prev` are the agents placed so far.
fn resolve(p: &Place, prev: &[Vec3], dr: f64, rs: f64, cell: f64) -> Vec3 {
    let reach = dr.max(rs);
    match p {
        Place::Box(x) => Vec3::new(x[0], x[1], x[2]) * reach,
        Place::ReachLattice(k) => Vec3::new(k[0].into(), k[1].into(), k[2].into()) * reach,
        Place::CellLattice(k) => Vec3::new(k[0].into(), k[1].into(), k[2].into()) * (0.5 * cell),
        Place::Offset {
            of,
            axis,
            negative,
            which,
        } => {
            let base = if prev.is_empty() {
                Vec3::zeros()
            } else {
                prev[of % prev.len()]
            };
            let d = match which {
                0 => dr,
                1 => rs,
                2 => reach,
                3 => 0.0, // coincident
                4 => reach * (1.0 - 1e-15),
                5 => 0.5 * cell,
                _ => 1.0, // the diagonal's sign
            };
            let d = if *negative { -d } else { d };
            let mut q = base;
            if *which == 6 {
                // A diagonal step (3-4-5 triangle) exactly one reach long in exact arithmetic.
                q[*axis] += 0.6 * reach * d.signum();
                q[(*axis + 1) % 3] += 0.8 * reach;
            } else {
                q[*axis] += d;
            }
            q
        }
        Place::Far(k, o) => {
            let base = match k {
                0 => f64::from((1u32 << 20) - 2) * cell,
                1 => 1e7 * cell,
                _ => 1e15,
            };
            Vec3::new(base, -base, 0.5 * base) + Vec3::new(o[0], o[1], o[2]) * reach
        }
        Place::NonFinite(k) => match k {
            0 => Vec3::new(f64::NAN, 0.0, 0.0),
            1 => Vec3::new(0.0, f64::INFINITY, 0.0),
            2 => Vec3::new(0.0, 0.0, f64::NEG_INFINITY),
            _ => Vec3::new(f64::NAN, f64::NAN, f64::NAN),
        },
    }
}

struct Fleet {
    params: FieldParams,
    agents: Vec<(u32, Vec3)>,
    obstacles: Vec<Obstacle>,
    centre: Vec3,
    c_dot: Vec3,
}

fn build(c: &Case) -> Fleet {
    let reach = c.dr_avoid.max(c.r_spacing);
    let mut g = NeighbourGrid::new();
    g.rebuild(reach, std::iter::empty());
    let cell = g.cell_size();
    let centre = Vec3::new(c.centre[0], c.centre[1], c.centre[2]) * reach;
    let hold = |mut p: Vec3| {
        if let Some(a) = c.held {
            if p[a.index()].is_finite() {
                p[a.index()] = centre[a.index()];
            }
        }
        p
    };
    let mut positions: Vec<Vec3> = Vec::new();
    for pl in &c.agents {
        let p = hold(resolve(pl, &positions, c.dr_avoid, c.r_spacing, cell));
        positions.push(p);
    }
    let mut id = 0u32;
    let agents: Vec<(u32, Vec3)> = positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            id += c.id_gaps.get(i).copied().unwrap_or(1);
            (id, *p)
        })
        .collect();
    let obstacles = c
        .obstacles
        .iter()
        .enumerate()
        .map(|(k, (pl, radius_kind, own_id))| {
            let radius = match radius_kind {
                0 => c.dr_avoid,
                1 => 2.0 * c.dr_avoid,
                2 => 0.0,
                3 => -1.0,
                4 => f64::NAN,
                5 => f64::INFINITY,
                6 => 3.0 * reach,
                _ => 0.5 * c.dr_avoid,
            };
            // Some obstacles carry an agent's id (a vehicle seen twice): the field skips those.
            let id = if *own_id && !agents.is_empty() {
                agents[k % agents.len()].0
            } else {
                1000 + k as u32
            };
            Obstacle {
                id,
                pos: hold(resolve(pl, &positions, radius.max(0.0), 0.0, cell)),
                radius,
            }
        })
        .collect();
    Fleet {
        params: params(c, 4.0 * reach),
        agents,
        obstacles,
        centre,
        c_dot: Vec3::new(c.c_dot[0], c.c_dot[1], c.c_dot[2]),
    }
}

fn bits(v: &Vec3) -> [u64; 3] {
    [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()]
}

/// Every field of every agent's terms, as bits (NaN-safe, unlike `==`).
fn assert_same_bits(want: &[Terms], got: &[Terms], what: &str) -> Result<(), TestCaseError> {
    prop_assert_eq!(want.len(), got.len(), "{}: lengths", what);
    for (k, (w, g)) in want.iter().zip(got).enumerate() {
        prop_assert_eq!(
            bits(&w.v),
            bits(&g.v),
            "{}: agent {} v {:?} vs {:?}",
            what,
            k,
            w.v,
            g.v
        );
        prop_assert_eq!(
            bits(&w.collision),
            bits(&g.collision),
            "{}: agent {} collision {:?} vs {:?}",
            what,
            k,
            w.collision,
            g.collision
        );
        prop_assert_eq!(
            bits(&w.dispersion),
            bits(&g.dispersion),
            "{}: agent {} dispersion {:?} vs {:?}",
            what,
            k,
            w.dispersion,
            g.dispersion
        );
        prop_assert_eq!(w.r.to_bits(), g.r.to_bits(), "{}: agent {} r", what, k);
        prop_assert_eq!(bits(&w.u), bits(&g.u), "{}: agent {} u", what, k);
        prop_assert_eq!(bits(&w.band), bits(&g.band), "{}: agent {} band", what, k);
    }
    Ok(())
}

proptest! {
    // Seeded, so a run is repeatable and a failure reproduces as it is.
    #![proptest_config(ProptestConfig {
        cases: 400,
        rng_seed: RngSeed::Fixed(0x6772_6964),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn grid_tick_is_bit_identical_to_naive(c in case()) {
        let f = build(&c);
        let naive = fleet_tick_naive(&f.params, &f.agents, f.centre, f.c_dot, &f.obstacles);
        let grid = fleet_tick_grid(&f.params, &f.agents, f.centre, f.c_dot, &f.obstacles);
        assert_same_bits(&naive, &grid, "fleet_tick_grid")?;
        let default = fleet_tick(&f.params, &f.agents, f.centre, f.c_dot, &f.obstacles);
        assert_same_bits(&naive, &default, "fleet_tick")?;
    }

    #[test]
    fn neighbours_contain_everyone_in_reach(c in case()) {
        let f = build(&c);
        let reach = c.dr_avoid.max(c.r_spacing);
        let mut g = NeighbourGrid::new();
        g.rebuild(reach, f.agents.iter().map(|a| a.1));
        let mut out = Vec::new();
        for (i, (_, p)) in f.agents.iter().enumerate() {
            g.neighbours(p, reach, Some(i as u32), &mut out);
            prop_assert!(out.windows(2).all(|w| w[0] < w[1]), "ascending: {:?}", out);
            for (j, (_, q)) in f.agents.iter().enumerate() {
                // Exactly the test pair_push applies.
                let in_reach = (p - q).norm() < reach;
                if j != i && in_reach {
                    prop_assert!(out.contains(&(j as u32)), "agent {} misses {} at {}", i, j, (p - q).norm());
                }
            }
        }
    }
}

/// One `FleetGrid` reused over fleets of changing size and parameters keeps
/// giving the naive bits (no stale cubes or buffers).
#[test]
fn reused_fleet_grid_matches_naive() {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let mut grid = FleetGrid::new();
    let mut out = Vec::new();
    for _ in 0..60 {
        let c = case().new_tree(&mut runner).unwrap().current();
        let f = build(&c);
        let naive = fleet_tick_naive(&f.params, &f.agents, f.centre, f.c_dot, &f.obstacles);
        grid.tick_into(
            &f.params,
            &f.agents,
            f.centre,
            f.c_dot,
            &f.obstacles,
            &mut out,
        );
        assert_same_bits(&naive, &out, "reused FleetGrid").unwrap();
    }
}

/// A fixed xorshift, so the large-fleet test needs no extra dependency.
struct Rng(u64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// SPEC section 6's geometry: N agents at random on a sphere sized for a
/// quarter of its capacity, `r_spacing = auto`.
fn spec6_fleet(n: usize, seed: u64) -> (FieldParams, Vec<(u32, Vec3)>) {
    let dr_avoid = 3.0;
    let r_star = dr_avoid * (n as f64).sqrt() / 2.0;
    let shape = Shape {
        r_star,
        gamma: 1.0,
        lambda: 1.0,
        dr_in: 2.0,
        dr_out: 2.0,
    };
    let params = FieldParams {
        shape,
        dr_avoid,
        r_spacing: shape.auto_spacing(n),
        gain: 1.0,
        v_max: 2.0,
        dispersion: Dispersion::Surface,
        feedforward: false,
        avoid_priority: true,
        held: None,
    };
    let mut rng = Rng(seed);
    let agents = (0..n)
        .map(|i| {
            let z = 2.0 * rng.next_f64() - 1.0;
            let phi = 2.0 * std::f64::consts::PI * rng.next_f64();
            let s = (1.0 - z * z).sqrt();
            (
                i as u32 + 1,
                Vec3::new(s * phi.cos(), s * phi.sin(), z) * r_star,
            )
        })
        .collect();
    (params, agents)
}

/// Large fleets on the band (SPEC 6), where the grid is the default path:
/// the same bits, and the test is not vacuous (many agents feel others).
#[test]
fn spec6_fleets_match_naive_and_interact() {
    for (n, seed) in [(GRID_MIN_AGENTS, 1), (500, 2), (2000, 3)] {
        let (params, agents) = spec6_fleet(n, seed);
        let obstacles: Vec<Obstacle> = (0..12)
            .map(|k| Obstacle {
                id: 100_000 + k,
                pos: agents[(k as usize * 7) % n].1 * 1.01,
                radius: 2.0 * params.dr_avoid,
            })
            .collect();
        for obs in [&obstacles[..0], &obstacles[..3], &obstacles[..]] {
            let naive = fleet_tick_naive(&params, &agents, Vec3::zeros(), Vec3::zeros(), obs);
            let grid = fleet_tick(&params, &agents, Vec3::zeros(), Vec3::zeros(), obs);
            assert_same_bits(&naive, &grid, "spec6").unwrap();
            let felt = grid
                .iter()
                .filter(|t| t.dispersion != Vec3::zeros() || t.collision != Vec3::zeros())
                .count();
            assert!(felt > n / 2, "n = {n}: only {felt} agents feel anyone");
        }
    }
}

/// Hand-made border cases: agents on the corners of cubes of side exactly
/// the reach, half the grid's cube side, and `dr_avoid`, with an agent
/// exactly at `dr_avoid` and one exactly at `r_spacing`.
#[test]
fn corners_and_thresholds_match_naive() {
    let dr_avoid = 3.0;
    let r_spacing = 5.0;
    let mut g = NeighbourGrid::new();
    g.rebuild(r_spacing, std::iter::empty());
    for side in [r_spacing, 0.5 * g.cell_size(), g.cell_size(), dr_avoid] {
        let mut agents = Vec::new();
        for k in 0..27u32 {
            let p = Vec3::new(
                f64::from(k % 3) - 1.0,
                f64::from((k / 3) % 3) - 1.0,
                f64::from(k / 9) - 1.0,
            ) * side;
            agents.push((k * 2 + 1, p));
        }
        agents.push((100, Vec3::new(dr_avoid, 0.0, 0.0) + agents[0].1));
        agents.push((101, Vec3::new(0.0, r_spacing, 0.0) + agents[0].1));
        agents.push((102, agents[13].1)); // coincident with the middle one
        let params = FieldParams {
            shape: Shape {
                r_star: 20.0,
                gamma: 1.0,
                lambda: 1.0,
                dr_in: 2.0,
                dr_out: 2.0,
            },
            dr_avoid,
            r_spacing,
            gain: 1.0,
            v_max: 2.0,
            dispersion: Dispersion::Thesis,
            feedforward: false,
            avoid_priority: false,
            held: None,
        };
        let naive = fleet_tick_naive(&params, &agents, Vec3::zeros(), Vec3::zeros(), &[]);
        let grid = fleet_tick_grid(&params, &agents, Vec3::zeros(), Vec3::zeros(), &[]);
        assert_same_bits(&naive, &grid, "corners").unwrap();
        assert!(naive.iter().any(|t| t.collision != Vec3::zeros()));
    }
}
