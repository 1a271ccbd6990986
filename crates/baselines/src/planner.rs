//! Local planners: a velocity for each robot towards its current target.

use hsam_sim::orca::{self, OrcaAgent, OrcaNeighbor, OrcaParams, OrcaScratch};
use hsam_sim::{DVec2, Env};
use pathfinding::prelude::astar;
use serde::{Deserialize, Serialize};

/// Robot-side ORCA parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrcaPlannerConfig {
    /// Time horizon against pedestrians and robots (s).
    #[serde(default = "d_time_horizon")]
    pub time_horizon: f64,
    /// Time horizon against static obstacles (s).
    #[serde(default = "d_time_horizon")]
    pub time_horizon_obst: f64,
    /// Added to the robot radius inside ORCA (m).
    #[serde(default = "d_safety_space")]
    pub safety_space: f64,
    /// Share of avoidance a robot takes towards a pedestrian: 0.5 is RVO2's
    /// reciprocal rule (CrowdNav's ORCA robot); 1.0 takes all of it, which
    /// suits pedestrians that do not see robots.
    #[serde(default = "d_half")]
    pub human_responsibility: f64,
}

/// Grid A* parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AstarConfig {
    /// Side of a grid cell (m).
    #[serde(default = "d_cell")]
    pub cell_size: f64,
    /// Margin (m) of the grid beyond the world square.
    #[serde(default = "d_margin")]
    pub grid_margin: f64,
    /// Pedestrians are blocked out to robot radius + pedestrian radius + this (m).
    #[serde(default = "d_inflation")]
    pub inflation: f64,
    /// Replan every this many steps (and whenever the target changes).
    #[serde(default = "d_replan")]
    pub replan_interval: u32,
}

fn d_time_horizon() -> f64 {
    5.0
}
fn d_safety_space() -> f64 {
    0.05
}
fn d_half() -> f64 {
    0.5
}
fn d_cell() -> f64 {
    0.5
}
fn d_margin() -> f64 {
    5.0
}
fn d_inflation() -> f64 {
    0.2
}
fn d_replan() -> u32 {
    4
}

impl Default for OrcaPlannerConfig {
    fn default() -> Self {
        Self {
            time_horizon: d_time_horizon(),
            time_horizon_obst: d_time_horizon(),
            safety_space: d_safety_space(),
            human_responsibility: d_half(),
        }
    }
}

impl OrcaPlannerConfig {
    /// The first out-of-range field: (name, what was expected, the value).
    pub fn check(&self) -> Result<(), (&'static str, &'static str, f64)> {
        for (f, v) in [("time_horizon", self.time_horizon), ("time_horizon_obst", self.time_horizon_obst)] {
            if !(v.is_finite() && v > 0.0) {
                return Err((f, "a finite number > 0", v));
            }
        }
        if !(self.safety_space.is_finite() && self.safety_space >= 0.0) {
            return Err(("safety_space", "a finite number >= 0", self.safety_space));
        }
        if !(0.0..=1.0).contains(&self.human_responsibility) {
            return Err(("human_responsibility", "a share in [0, 1]", self.human_responsibility));
        }
        Ok(())
    }
}

impl Default for AstarConfig {
    fn default() -> Self {
        Self { cell_size: d_cell(), grid_margin: d_margin(), inflation: d_inflation(), replan_interval: d_replan() }
    }
}

/// The velocity that reaches `target` in one step, capped at `v_max`.
pub fn toward(from: DVec2, target: DVec2, v_max: f64, dt: f64) -> DVec2 {
    ((target - from) / dt).clamp_length_max(v_max)
}

/// ORCA for robots: each robot avoids pedestrians and other robots within its
/// sensor range (and static obstacles), preferring the straight line to its
/// target.
#[derive(Clone, Debug, Default)]
pub struct OrcaPlanner {
    pub cfg: OrcaPlannerConfig,
    scratch: OrcaScratch,
    idx: Vec<(f64, usize)>,
    neighbors: Vec<OrcaNeighbor>,
    obstacle_idx: Vec<(f64, usize)>,
    obstacle_ids: Vec<usize>,
    prefs: Vec<DVec2>,
}

impl OrcaPlanner {
    pub fn new(cfg: OrcaPlannerConfig) -> Self {
        Self { cfg, ..Self::default() }
    }

    /// Every robot's ORCA velocity, preferring the straight line at `v_pref`
    /// to `targets[i]` (or, where that is `None`, its current target).
    pub fn plan(&mut self, env: &Env, targets: &[Option<usize>], out: &mut [DVec2]) {
        let sc = env.config();
        let mut prefs = std::mem::take(&mut self.prefs);
        prefs.clear();
        prefs.extend(env.robots().iter().zip(targets).map(|(r, t)| {
            t.or(r.target).map_or(DVec2::ZERO, |t| toward(r.position, env.pois()[t].position, sc.robots.v_pref, sc.time_step))
        }));
        self.avoid(env, &prefs, out);
        self.prefs = prefs;
    }

    /// `velocities` replaced by ORCA's velocities for them as preferred
    /// velocities ([`OrcaPlanner::avoid`]): a safety layer over another
    /// controller's velocities.
    pub fn shield(&mut self, env: &Env, velocities: &mut [DVec2]) {
        let mut prefs = std::mem::take(&mut self.prefs);
        prefs.clear();
        prefs.extend_from_slice(velocities);
        self.avoid(env, &prefs, velocities);
        self.prefs = prefs;
    }

    /// Every robot's ORCA velocity given its preferred velocity `prefs[i]`:
    /// the velocity closest to it that ORCA deems collision-free against the
    /// pedestrians and other robots in sensor range (and static obstacles).
    pub fn avoid(&mut self, env: &Env, prefs: &[DVec2], out: &mut [DVec2]) {
        let sc = env.config();
        let robots = env.robots();
        let humans = env.humans();
        let n_h = humans.len();
        let radius = sc.robots.radius + self.cfg.safety_space;
        let params =
            OrcaParams { time_step: sc.time_step, time_horizon: self.cfg.time_horizon, time_horizon_obst: self.cfg.time_horizon_obst };
        for (i, r) in robots.iter().enumerate() {
            let pref = prefs[i];
            let cands = humans
                .iter()
                .enumerate()
                .map(|(j, h)| (j, h.position))
                .chain(robots.iter().enumerate().filter(|&(j, _)| j != i).map(|(j, o)| (n_h + j, o.position)));
            orca::select_neighbors(r.position, cands, sc.robots.sensor_range, usize::MAX, &mut self.idx);
            self.neighbors.clear();
            for &(_, j) in &self.idx {
                self.neighbors.push(if j < n_h {
                    let h = &humans[j];
                    OrcaNeighbor {
                        position: h.position,
                        velocity: h.velocity,
                        radius: sc.humans.radius,
                        responsibility: self.cfg.human_responsibility,
                    }
                } else {
                    let o = &robots[j - n_h];
                    OrcaNeighbor { position: o.position, velocity: o.velocity, radius, responsibility: 0.5 }
                });
            }
            self.obstacle_ids.clear();
            if !env.obstacles().is_empty() {
                env.obstacles().neighbors_into(r.position, self.cfg.time_horizon_obst * sc.robots.v_pref + radius, &mut self.obstacle_idx);
                self.obstacle_ids.extend(self.obstacle_idx.iter().map(|x| x.1));
            }
            let agent = OrcaAgent { position: r.position, velocity: r.velocity, radius, max_speed: sc.robots.v_pref, pref_velocity: pref };
            out[i] = orca::compute_new_velocity(&agent, &self.neighbors, env.obstacles(), &self.obstacle_ids, &params, &mut self.scratch);
        }
    }
}

/// A* on an occupancy grid: pedestrians (at planning time) and obstacles are
/// inflated static obstacles; 8-connected moves without corner cutting;
/// replanned every `replan_interval` steps; waypoints followed at `v_pref`.
/// When no path exists the robot waits in place until the next replan.
#[derive(Clone, Debug, Default)]
pub struct AstarPlanner {
    pub cfg: AstarConfig,
    paths: Vec<Vec<DVec2>>,
    planned_for: Vec<Option<usize>>,
    last_plan: Vec<u32>,
    grid: Vec<bool>,
    static_grid: Vec<bool>,
    side: i32,
    origin: f64,
}

type Cell = (i32, i32);

impl AstarPlanner {
    pub fn new(cfg: AstarConfig) -> Self {
        Self { cfg, ..Self::default() }
    }

    pub fn reset(&mut self, env: &Env) {
        let n = env.robots().len();
        self.paths = vec![Vec::new(); n];
        self.planned_for = vec![None; n];
        self.last_plan = vec![0; n];
        let half = env.config().world.size / 2.0 + self.cfg.grid_margin;
        self.origin = -half;
        self.side = (2.0 * half / self.cfg.cell_size).ceil() as i32;
        let clearance = env.config().robots.radius + self.cfg.inflation;
        let verts = &env.obstacles().vertices;
        self.static_grid = vec![false; (self.side * self.side) as usize];
        for y in 0..self.side {
            for x in 0..self.side {
                let c = self.center((x, y));
                let blocked = verts.iter().any(|v| orca::dist_sq_point_segment(v.point, verts[v.next].point, c) < clearance * clearance);
                self.static_grid[(y * self.side + x) as usize] = blocked;
            }
        }
    }

    fn cell(&self, p: DVec2) -> Cell {
        let f = |v: f64| (((v - self.origin) / self.cfg.cell_size).floor() as i32).clamp(0, self.side - 1);
        (f(p.x), f(p.y))
    }

    fn center(&self, c: Cell) -> DVec2 {
        DVec2::new(self.origin + (c.0 as f64 + 0.5) * self.cfg.cell_size, self.origin + (c.1 as f64 + 0.5) * self.cfg.cell_size)
    }

    fn blocked(&self, c: Cell) -> bool {
        c.0 < 0 || c.1 < 0 || c.0 >= self.side || c.1 >= self.side || self.grid[(c.1 * self.side + c.0) as usize]
    }

    fn rebuild_grid(&mut self, env: &Env) {
        self.grid.clone_from(&self.static_grid);
        let r = env.config().robots.radius + env.config().humans.radius + self.cfg.inflation;
        let k = (r / self.cfg.cell_size).ceil() as i32;
        for h in env.humans() {
            let (cx, cy) = self.cell(h.position);
            for y in cy - k..=cy + k {
                for x in cx - k..=cx + k {
                    if x >= 0 && y >= 0 && x < self.side && y < self.side && self.center((x, y)).distance(h.position) < r {
                        self.grid[(y * self.side + x) as usize] = true;
                    }
                }
            }
        }
    }

    fn search(&self, from: DVec2, to: DVec2) -> Option<Vec<DVec2>> {
        let start = self.cell(from);
        let goal = self.cell(to);
        if self.blocked(goal) {
            return None;
        }
        let octile = |c: &Cell| {
            let dx = (c.0 - goal.0).abs();
            let dy = (c.1 - goal.1).abs();
            10 * dx.max(dy) + 4 * dx.min(dy)
        };
        let successors = |c: &Cell| {
            let mut out: Vec<(Cell, i32)> = Vec::with_capacity(8);
            for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
                let n = (c.0 + dx, c.1 + dy);
                let diagonal = dx != 0 && dy != 0;
                if self.blocked(n) || (diagonal && (self.blocked((c.0 + dx, c.1)) || self.blocked((c.0, c.1 + dy)))) {
                    continue;
                }
                out.push((n, if diagonal { 14 } else { 10 }));
            }
            out
        };
        // The start cell may be inside an inflated pedestrian: plan from it anyway.
        let (cells, _) = astar(&start, successors, octile, |c| *c == goal)?;
        let mut path: Vec<DVec2> = cells.into_iter().skip(1).map(|c| self.center(c)).collect();
        path.pop();
        path.push(to);
        path.reverse(); // next waypoint at the back
        Some(path)
    }

    pub fn plan(&mut self, env: &Env, targets: &[Option<usize>], out: &mut [DVec2]) {
        let sc = env.config();
        let step = env.step_count();
        let mut grid_built = false;
        for (i, r) in env.robots().iter().enumerate() {
            let Some(t) = targets[i].or(r.target) else {
                out[i] = DVec2::ZERO;
                continue;
            };
            let due = self.planned_for[i] != Some(t) || step >= self.last_plan[i] + self.cfg.replan_interval;
            if due {
                if !grid_built {
                    self.rebuild_grid(env);
                    grid_built = true;
                }
                self.paths[i] = self.search(r.position, env.pois()[t].position).unwrap_or_default();
                self.planned_for[i] = Some(t);
                self.last_plan[i] = step;
            }
            let path = &mut self.paths[i];
            // Drop waypoints reached within this step's reach.
            while path.len() > 1 && path.last().is_some_and(|w| w.distance(r.position) < 0.5 * self.cfg.cell_size) {
                path.pop();
            }
            out[i] = path.last().map_or(DVec2::ZERO, |&w| toward(r.position, w, sc.robots.v_pref, sc.time_step));
        }
    }
}
