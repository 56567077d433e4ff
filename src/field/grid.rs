//! Uniform-grid neighbour search for the fleet field tick (SPEC section 0,
//! 1.4 and 6).
//!
//! The naive tick lets every agent look at every other: O(N^2). Here the
//! fleet frame is cut into cubes whose side is (a hair more than) twice the
//! reach of the pushes, `max(dr_avoid, r_spacing)` for agents and the
//! largest radius for obstacles (SPEC 3.3). Everyone within reach of a
//! point then lies in the 2 x 2 x 2 block of cubes on the point's side of
//! its own cube's centre along each axis: 8 cubes to look in. (Cubes of one
//! reach need 27; measured slower on SPEC 6's fleets, where most cubes hold
//! at most one agent and the probes, not the distance checks, cost.)
//!
//! The search only chooses *candidates*: it never drops an agent that
//! [`pair_push`](super::pair_push) would accept and may keep a few that it
//! rejects. The candidates are handed to
//! [`agent_command_with`](super::agent_command_with) in the order of the
//! input slice, so it sums exactly the same pushes in exactly the same order
//! as the naive tick: the result is the same bits (tested in
//! `tests/grid_equivalence.rs`).
//!
//! Why a cube's side is `2 reach (1 + 1e-5)` and not exactly `2 reach`:
//! with rounding, two points whose computed distance is just below `reach`
//! may be a few ulps more than `reach` apart along one axis, and a point's
//! cube coordinates are rounded too; the margin (5e-6 of a cube on the tight
//! side) covers both with room to spare for cube coordinates up to `2^20`
//! (rounding there is below 1e-9 of a cube). A finite point beyond that is
//! kept in a short "far" list that every query scans, and a query from such
//! a point scans everything. Non-finite points are in no cube: the field
//! ignores them (they are never within reach of anything).
//!
//! Cubes live in an open-addressing hash table that is rebuilt in place each
//! tick; a [`FleetGrid`] kept across ticks allocates nothing once its
//! buffers have grown to the fleet's size.

use super::{agent_command_with, AgentInput, AvoidTerm, FieldParams, Obstacle, Terms, Vec3};

/// Relative margin of the cube side over twice the reach (see the module docs).
const CELL_MARGIN: f64 = 1e-5;

/// Largest cube coordinate (in cubes from the origin, per axis) a point may
/// have and still be put in a cube: the coordinates of a cube and of its
/// neighbours, plus [`KEY_OFFSET`], fit the 21 bits each gets in a key.
const CELL_LIMIT: f64 = ((1u64 << 20) - 2) as f64;

/// Added to each cube coordinate to make it positive in a key.
const KEY_OFFSET: i32 = 1 << 20;

/// Relative slack of the distance filter: it keeps a candidate whose squared
/// distance is at most `reach^2 (1 + FILTER_SLACK)`, a hair more than
/// `pair_push` accepts, so rounding can only add candidates, never drop one.
const FILTER_SLACK: f64 = 1e-9;

/// With this many obstacles or fewer every agent simply gets them all (as
/// the naive tick does); with more they are searched in their own grid.
const OBSTACLE_GRID_MIN: usize = 8;

/// Fleets smaller than this are ticked naively by [`super::fleet_tick`]:
/// building the grid costs more than it saves (on SPEC 6's fleets naive is
/// faster at 10 agents and 2.5 times slower at 100, see `BENCHMARKS.md`;
/// 32 is a round number in between, not a measured crossover). The result
/// is the same bits either way.
pub const GRID_MIN_AGENTS: usize = 32;

/// One cube of the hash table. `len == 0` marks an empty slot.
#[derive(Debug, Clone, Copy)]
struct Slot {
    /// The cube's coordinates, packed by [`pack`].
    key: u64,
    /// Index of the cube's first point in `entries` (after the build).
    start: u32,
    /// Number of points in the cube.
    len: u32,
}

const EMPTY_SLOT: Slot = Slot {
    key: 0,
    start: 0,
    len: 0,
};

/// Where a point went when the grid was built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Placement {
    /// In the cube at this slot of the table.
    Cell(u32),
    /// Finite but too far from the origin for a cube: in the far list.
    Far,
}

/// A uniform grid over a set of points (fleet frame, NED metres) that
/// answers "who may be within `reach` of this position", for a reach fixed
/// when the grid is built.
///
/// Points are known by their index in the slice or iterator the grid was
/// built from; every answer is in ascending index order.
#[derive(Debug, Clone, Default)]
pub struct NeighbourGrid {
    /// Side of a cube, metres; 0 when the grid is in "everyone" mode.
    cell: f64,
    /// `1 / cell`.
    inv_cell: f64,
    /// The reach the grid was built for, metres.
    reach: f64,
    /// No usable cube size (reach not finite or not positive): every query
    /// returns every finite point, as the naive sum would look at them all.
    everyone: bool,
    /// Open-addressing table of the occupied cubes; its length is a power of two.
    slots: Vec<Slot>,
    /// `64 - log2(slots.len())`: the hash's top bits pick the slot.
    shift: u32,
    /// The points in cubes, grouped by cube, ascending index within a cube.
    entries: Vec<(u32, Vec3)>,
    /// Finite points outside the cube range, ascending index.
    far: Vec<(u32, Vec3)>,
    /// Every finite point, ascending index (for "everyone" mode and far queries).
    all: Vec<(u32, Vec3)>,
    /// Where each finite point went (by its place in `all`), used while building.
    placement: Vec<Placement>,
}

fn finite(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// A cube's coordinates (each within `CELL_LIMIT + 1` of 0) as one key,
/// 21 bits each.
fn pack(key: [i32; 3]) -> u64 {
    let field = |c: i32| u64::from((c + KEY_OFFSET) as u32);
    (field(key[0]) << 42) | (field(key[1]) << 21) | field(key[2])
}

/// Multiplicative hashing: the caller takes the top bits.
fn hash(key: u64) -> u64 {
    key.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

impl NeighbourGrid {
    /// An empty grid (every query answers nothing until it is built).
    pub fn new() -> Self {
        Self::default()
    }

    /// The side of a cube, metres (`2 reach (1 + 1e-5)`), or 0 when the
    /// reach gave no usable cube size and every query scans every point.
    pub fn cell_size(&self) -> f64 {
        self.cell
    }

    /// The reach the grid was last built for, metres.
    pub fn reach(&self) -> f64 {
        self.reach
    }

    /// Rebuild the grid over `points` (fleet frame, NED metres) for
    /// queries up to `reach` metres, reusing the buffers. Non-finite points
    /// are left out. A reach that is not finite and positive puts the grid
    /// in "everyone" mode: every query returns every finite point.
    pub fn rebuild<I>(&mut self, reach: f64, points: I)
    where
        I: IntoIterator<Item = Vec3>,
    {
        self.reach = reach;
        self.entries.clear();
        self.far.clear();
        self.all.clear();
        self.placement.clear();
        for (i, p) in points.into_iter().enumerate() {
            if finite(&p) {
                self.all.push((i as u32, p));
            }
        }
        let cell = 2.0 * reach * (1.0 + CELL_MARGIN);
        let inv_cell = 1.0 / cell;
        self.everyone =
            !(reach > 0.0 && cell.is_finite() && inv_cell.is_finite() && inv_cell > 0.0);
        if self.everyone {
            self.cell = 0.0;
            self.inv_cell = 0.0;
            self.slots.clear();
            return;
        }
        self.cell = cell;
        self.inv_cell = inv_cell;

        let capacity = (2 * self.all.len()).next_power_of_two().max(16);
        self.slots.clear();
        self.slots.resize(capacity, EMPTY_SLOT);
        self.shift = 64 - capacity.trailing_zeros();

        // Count the points of each cube.
        for k in 0..self.all.len() {
            let p = self.all[k].1;
            let place = match self.key_of(&p) {
                Some(key) => Placement::Cell(self.insert(key)),
                None => Placement::Far,
            };
            self.placement.push(place);
        }
        // Each occupied slot's `start` becomes the end of its run...
        let mut acc = 0u32;
        for s in self.slots.iter_mut() {
            if s.len != 0 {
                acc += s.len;
                s.start = acc;
            }
        }
        // ...and filling back to front moves it to the run's start, leaving
        // each cube's points in ascending index order.
        self.entries.resize(acc as usize, (0, Vec3::zeros()));
        for k in (0..self.all.len()).rev() {
            match self.placement[k] {
                Placement::Cell(slot) => {
                    let s = &mut self.slots[slot as usize];
                    s.start -= 1;
                    self.entries[s.start as usize] = self.all[k];
                }
                Placement::Far => {}
            }
        }
        for k in 0..self.all.len() {
            if self.placement[k] == Placement::Far {
                self.far.push(self.all[k]);
            }
        }
    }

    /// The cube of a finite point, or `None` if it is too far out for one.
    fn key_of(&self, p: &Vec3) -> Option<[i32; 3]> {
        self.locate(p).map(|(key, _)| key)
    }

    /// The cube of a finite point and the lowest corner of the 2 x 2 x 2
    /// block to search around it (per axis: the cube below if the point is
    /// in the lower half of its cube, else its own), or `None` if it is too
    /// far out for a cube.
    fn locate(&self, p: &Vec3) -> Option<([i32; 3], [i32; 3])> {
        let mut key = [0i32; 3];
        let mut low = [0i32; 3];
        for ((k, l), x) in key.iter_mut().zip(low.iter_mut()).zip(p.iter()) {
            let q = x * self.inv_cell;
            // Also false for NaN (not that a finite point gives one).
            if q.is_nan() || q.abs() > CELL_LIMIT {
                return None;
            }
            // `floor` without the libm call (x86-64's baseline has no
            // rounding instruction): in range by the check above, so the
            // truncating cast is exact.
            let t = q as i32;
            *k = if f64::from(t) > q { t - 1 } else { t };
            let cube = f64::from(*k);
            // Rounding of q - cube is at most an ulp of q: within the margin.
            *l = if q - cube < 0.5 { *k - 1 } else { *k };
        }
        Some((key, low))
    }

    /// Count one more point in the cube `key`; returns its slot.
    fn insert(&mut self, key: [i32; 3]) -> u32 {
        let key = pack(key);
        let mask = self.slots.len() - 1;
        let mut i = (hash(key) >> self.shift) as usize;
        loop {
            let s = &mut self.slots[i];
            if s.len == 0 {
                s.key = key;
                s.len = 1;
                return i as u32;
            }
            if s.key == key {
                s.len += 1;
                return i as u32;
            }
            i = (i + 1) & mask;
        }
    }

    /// The points of the cube `key` (empty if it has none).
    fn cell_points(&self, key: [i32; 3]) -> &[(u32, Vec3)] {
        let key = pack(key);
        let mask = self.slots.len() - 1;
        let mut i = (hash(key) >> self.shift) as usize;
        loop {
            let s = &self.slots[i];
            if s.len == 0 {
                return &[];
            }
            if s.key == key {
                let start = s.start as usize;
                return &self.entries[start..start + s.len as usize];
            }
            i = (i + 1) & mask;
        }
    }

    /// Call `f(index, position)` for every point that may be within the
    /// grid's reach of `p`: everyone in the 8 cubes of the block around
    /// `p`, plus the far list (or every point, for a far `p` or in
    /// "everyone" mode). In no particular order; nothing for a non-finite
    /// `p`. May include points beyond the reach, and `p` itself if it is one
    /// of the points.
    pub fn for_each_candidate<F>(&self, p: &Vec3, mut f: F)
    where
        F: FnMut(u32, &Vec3),
    {
        if !finite(p) {
            return;
        }
        let block = if self.everyone { None } else { self.locate(p) };
        let Some((_, [x, y, z])) = block else {
            for (i, q) in &self.all {
                f(*i, q);
            }
            return;
        };
        for dx in 0..2 {
            for dy in 0..2 {
                for dz in 0..2 {
                    for (i, q) in self.cell_points([x + dx, y + dy, z + dz]) {
                        f(*i, q);
                    }
                }
            }
        }
        for (i, q) in &self.far {
            f(*i, q);
        }
    }

    /// Replace `out` with the indices of the points that may be within
    /// `reach` metres of `p` (at most the grid's reach), ascending, leaving
    /// out `skip` (the querying point's own index, if it is one). Everyone
    /// whose distance the field computes as below `reach` is in; a few just
    /// beyond it may be too.
    pub fn neighbours(&self, p: &Vec3, reach: f64, skip: Option<u32>, out: &mut Vec<u32>) {
        out.clear();
        let limit = reach * reach * (1.0 + FILTER_SLACK);
        self.for_each_candidate(p, |i, q| {
            if Some(i) != skip && (p - q).norm_squared() <= limit {
                out.push(i);
            }
        });
        out.sort_unstable();
    }
}

/// The fleet field tick with grid neighbour search, keeping its buffers
/// from one tick to the next.
#[derive(Debug, Clone, Default)]
pub struct FleetGrid {
    agents: NeighbourGrid,
    obstacles: NeighbourGrid,
    near_agents: Vec<u32>,
    near_obstacles: Vec<u32>,
    others: Vec<(u32, Vec3)>,
    obstacle_buf: Vec<Obstacle>,
    scratch: Vec<(u32, AvoidTerm)>,
}

impl FleetGrid {
    /// A fleet grid with empty buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// The command for every agent (SPEC 1.5), the same bits as
    /// [`super::fleet_tick_naive`], written into `out` (cleared first; one
    /// entry per agent, in the order of `agents`).
    ///
    /// `agents` are `(id, position)` in the fleet frame (NED metres), in
    /// ascending id order; `centre` is the formation centre (NED metres) and
    /// `centre_velocity` its velocity (m/s).
    pub fn tick_into(
        &mut self,
        params: &FieldParams,
        agents: &[(u32, Vec3)],
        centre: Vec3,
        centre_velocity: Vec3,
        obstacles: &[Obstacle],
        out: &mut Vec<Terms>,
    ) {
        out.clear();
        out.reserve(agents.len());
        // pair_push's reach for two agents.
        let reach = params.dr_avoid.max(params.r_spacing);
        self.agents.rebuild(reach, agents.iter().map(|(_, p)| *p));

        let search_obstacles = obstacles.len() > OBSTACLE_GRID_MIN;
        if search_obstacles {
            // Obstacles the field would skip (non-finite radius) do not set the cube size.
            let ob_reach = obstacles
                .iter()
                .filter(|o| o.radius.is_finite() && finite(&o.pos))
                .map(|o| o.radius)
                .fold(0.0, f64::max);
            self.obstacles
                .rebuild(ob_reach, obstacles.iter().map(|o| o.pos));
        }

        for (k, (id, pos)) in agents.iter().enumerate() {
            self.agents
                .neighbours(pos, reach, Some(k as u32), &mut self.near_agents);
            self.others.clear();
            self.others
                .extend(self.near_agents.iter().map(|&j| agents[j as usize]));

            let near_obstacles: &[Obstacle] = if search_obstacles {
                self.near_obstacles.clear();
                let near = &mut self.near_obstacles;
                self.obstacles.for_each_candidate(pos, |j, q| {
                    let r = obstacles[j as usize].radius.max(0.0);
                    if (pos - q).norm_squared() <= r * r * (1.0 + FILTER_SLACK) {
                        near.push(j);
                    }
                });
                self.near_obstacles.sort_unstable();
                self.obstacle_buf.clear();
                self.obstacle_buf
                    .extend(self.near_obstacles.iter().map(|&j| obstacles[j as usize]));
                &self.obstacle_buf
            } else {
                obstacles
            };

            out.push(agent_command_with(
                params,
                &AgentInput {
                    id: *id,
                    pos: *pos,
                    centre,
                    centre_velocity,
                    others: &self.others,
                    obstacles: near_obstacles,
                },
                &mut self.scratch,
            ));
        }
    }

    /// [`FleetGrid::tick_into`] returning a new vector.
    pub fn tick(
        &mut self,
        params: &FieldParams,
        agents: &[(u32, Vec3)],
        centre: Vec3,
        centre_velocity: Vec3,
        obstacles: &[Obstacle],
    ) -> Vec<Terms> {
        let mut out = Vec::with_capacity(agents.len());
        self.tick_into(params, agents, centre, centre_velocity, obstacles, &mut out);
        out
    }
}

/// The command for every agent of a fleet by grid neighbour search, whatever
/// its size: the same bits as [`super::fleet_tick_naive`]. `agents` in
/// ascending id order (fleet frame, NED metres); the result is in the same
/// order. Allocates its buffers for this one call: keep a [`FleetGrid`] to
/// reuse them.
pub fn fleet_tick_grid(
    params: &FieldParams,
    agents: &[(u32, Vec3)],
    centre: Vec3,
    centre_velocity: Vec3,
    obstacles: &[Obstacle],
) -> Vec<Terms> {
    FleetGrid::new().tick(params, agents, centre, centre_velocity, obstacles)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn brute(points: &[Vec3], p: &Vec3, reach: f64, skip: Option<u32>) -> Vec<u32> {
        points
            .iter()
            .enumerate()
            .filter(|(i, q)| Some(*i as u32) != skip && (p - *q).norm() < reach)
            .map(|(i, _)| i as u32)
            .collect()
    }

    fn contains_all(got: &[u32], want: &[u32]) -> bool {
        want.iter().all(|w| got.contains(w))
    }

    #[test]
    fn finds_neighbours_across_cell_borders() {
        let reach = 2.0;
        let mut g = NeighbourGrid::new();
        let c = 2.0 * reach * (1.0 + CELL_MARGIN);
        let h = 0.5 * c;
        // Points on and around the cube borders and centres, some just in reach of each other.
        let points = vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(c, 0.0, 0.0),
            Vec3::new(-c, 0.0, 0.0),
            Vec3::new(c - 1e-12, c, -c),
            Vec3::new(2.0 * c, 0.0, 0.0),
            Vec3::new(reach - 1e-9, 0.0, 0.0),
            Vec3::new(0.0, -reach + 1e-9, 0.0),
            Vec3::new(0.0, 0.0, reach),
            Vec3::new(h, h, h),
            Vec3::new(h + reach - 1e-9, h, h - reach + 1e-9),
            Vec3::new(-h, c + h, 0.0),
            Vec3::new(-h, c + h - reach + 1e-9, 0.0),
        ];
        g.rebuild(reach, points.iter().copied());
        assert_eq!(g.cell_size(), c);
        let mut out = Vec::new();
        for (i, p) in points.iter().enumerate() {
            g.neighbours(p, reach, Some(i as u32), &mut out);
            let want = brute(&points, p, reach, Some(i as u32));
            assert!(
                contains_all(&out, &want),
                "point {i}: {out:?} lacks some of {want:?}"
            );
            assert!(out.windows(2).all(|w| w[0] < w[1]), "ascending: {out:?}");
            assert!(!out.contains(&(i as u32)));
        }
        // Two cubes away is out of the search.
        g.neighbours(&points[0], reach, Some(0), &mut out);
        assert!(!out.contains(&4));
    }

    #[test]
    fn non_finite_points_are_nowhere_and_far_points_are_found() {
        let reach = 1.0;
        let big = 1e12; // beyond 2^20 cubes of 2 m
        let points = [
            Vec3::new(f64::NAN, 0.0, 0.0),
            Vec3::new(big, 0.0, 0.0),
            Vec3::new(big + 0.5, 0.0, 0.0),
            Vec3::new(0.0, f64::INFINITY, 0.0),
            Vec3::new(0.3, 0.0, 0.0),
            Vec3::new(0.0, 0.0, 0.0),
        ];
        let mut g = NeighbourGrid::new();
        g.rebuild(reach, points.iter().copied());
        let mut out = Vec::new();
        g.neighbours(&points[1], reach, Some(1), &mut out);
        assert_eq!(out, vec![2]);
        g.neighbours(&points[2], reach, Some(2), &mut out);
        assert_eq!(out, vec![1]);
        g.neighbours(&points[5], reach, Some(5), &mut out);
        assert_eq!(out, vec![4]);
        // A non-finite query finds no one and does not hang.
        g.neighbours(&points[0], reach, Some(0), &mut out);
        assert!(out.is_empty());
        g.neighbours(&points[3], reach, Some(3), &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn unusable_reach_means_everyone() {
        let points = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(1e3, 0.0, 0.0)];
        let mut g = NeighbourGrid::new();
        let mut out = Vec::new();
        for reach in [f64::NAN, f64::INFINITY, 0.0, -1.0, f64::MAX] {
            g.rebuild(reach, points.iter().copied());
            assert_eq!(g.cell_size(), 0.0, "reach {reach}");
            let mut seen = Vec::new();
            g.for_each_candidate(&points[0], |i, _| seen.push(i));
            assert_eq!(seen, vec![0, 1], "reach {reach}");
        }
        g.rebuild(f64::INFINITY, points.iter().copied());
        g.neighbours(&points[0], f64::INFINITY, Some(0), &mut out);
        assert_eq!(out, vec![1]);
    }

    #[test]
    fn rebuild_reuses_and_forgets() {
        let mut g = NeighbourGrid::new();
        let mut out = Vec::new();
        g.rebuild(
            1.0,
            (0..100).map(|i| Vec3::new(f64::from(i) * 0.5, 0.0, 0.0)),
        );
        g.neighbours(&Vec3::new(10.2, 0.0, 0.0), 1.0, None, &mut out);
        assert_eq!(out, vec![19, 20, 21, 22]);
        g.rebuild(1.0, [Vec3::new(50.0, 0.0, 0.0)]);
        g.neighbours(&Vec3::new(10.0, 0.0, 0.0), 1.0, None, &mut out);
        assert!(out.is_empty());
        g.neighbours(&Vec3::new(50.5, 0.0, 0.0), 1.0, None, &mut out);
        assert_eq!(out, vec![0]);
    }

    #[test]
    fn many_points_in_one_cube_and_negative_coordinates() {
        let mut g = NeighbourGrid::new();
        let points: Vec<Vec3> = (0..50)
            .map(|i| Vec3::new(-0.01 * f64::from(i), -3.0, -7.0))
            .collect();
        g.rebuild(5.0, points.iter().copied());
        let mut out = Vec::new();
        g.neighbours(&Vec3::new(-0.2, -3.0, -7.0), 5.0, None, &mut out);
        assert_eq!(out, (0..50).collect::<Vec<u32>>());
    }
}
