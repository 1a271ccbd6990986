//! Optimal Reciprocal Collision Avoidance with RVO2 2.0 semantics.
//!
//! A pure function of (agent, neighbours, obstacles, parameters), following
//! `RVO::Agent::computeNewVelocity` of the RVO2 library (van den Berg et al.):
//! obstacle ORCA lines first, then one line per agent neighbour with the
//! reciprocal share of the avoidance vector `u`, then linear programs 2 and 3.
//! Neighbour selection mirrors `Agent::computeNeighbors` (agents closer than
//! `neighbor_dist`, at most `max_neighbors`, nearest first; obstacle edges
//! within `time_horizon_obst · max_speed + radius` that face the agent).
//!
//! Differences from RVO2, all deliberate: arithmetic is `f64` instead of
//! `f32` (results agree to ~1e-5 m/s, see the fixture test); obstacle edges
//! are not split by a k-d tree (RVO2 splits an edge whose supporting line
//! crosses another obstacle's edge; for obstacle sets without such crossings
//! the two are identical); the reciprocal share is a per-neighbour
//! `responsibility` (RVO2 fixes it at ½) so that a robot can take full
//! responsibility towards pedestrians that do not see it.

use glam::DVec2;

/// RVO2's `RVO_EPSILON`.
pub const EPSILON: f64 = 1e-5;

/// A directed line; the permitted half-plane lies to its left.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Line {
    pub point: DVec2,
    pub direction: DVec2,
}

/// Time parameters of one ORCA query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrcaParams {
    /// Simulation time step (s); used for the collision cut-off circle.
    pub time_step: f64,
    /// Time horizon against other agents (s).
    pub time_horizon: f64,
    /// Time horizon against static obstacles (s).
    pub time_horizon_obst: f64,
}

/// The agent whose velocity is being computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrcaAgent {
    pub position: DVec2,
    pub velocity: DVec2,
    /// Radius used by ORCA (physical radius plus any safety space).
    pub radius: f64,
    pub max_speed: f64,
    pub pref_velocity: DVec2,
}

/// Another agent as the computing agent sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrcaNeighbor {
    pub position: DVec2,
    pub velocity: DVec2,
    pub radius: f64,
    /// Share of the avoidance vector this agent takes on: ½ in RVO2
    /// (reciprocal), 1 when the other agent does not avoid us.
    pub responsibility: f64,
}

/// One vertex of a processed obstacle polygon (RVO2's `Obstacle`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleVertex {
    pub point: DVec2,
    /// Index of the next vertex of the same polygon.
    pub next: usize,
    /// Index of the previous vertex of the same polygon.
    pub prev: usize,
    /// Unit vector from this vertex to the next.
    pub unit_dir: DVec2,
    pub is_convex: bool,
}

/// Static obstacles processed as in `RVOSimulator::addObstacle`: polygons
/// listed counter-clockwise; a polygon of two vertices is a segment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Obstacles {
    pub vertices: Vec<ObstacleVertex>,
}

impl Obstacles {
    /// Processes polygons (each at least two vertices, counter-clockwise).
    pub fn new(polygons: &[Vec<DVec2>]) -> Self {
        let mut vertices = Vec::new();
        for poly in polygons {
            let n = poly.len();
            let base = vertices.len();
            for i in 0..n {
                let next = (i + 1) % n;
                let prev = (i + n - 1) % n;
                let is_convex = if n == 2 { true } else { left_of(poly[prev], poly[i], poly[next]) >= 0.0 };
                vertices.push(ObstacleVertex {
                    point: poly[i],
                    next: base + next,
                    prev: base + prev,
                    unit_dir: (poly[next] - poly[i]).normalize(),
                    is_convex,
                });
            }
        }
        Self { vertices }
    }

    pub fn is_empty(&self) -> bool {
        self.vertices.is_empty()
    }

    /// Obstacle edges that constrain an agent at `position`, nearest first
    /// (RVO2 `computeObstacleNeighbors`): the agent is strictly on the edge's
    /// right (outer) side and within `range` of the segment.
    pub fn neighbors_into(&self, position: DVec2, range: f64, out: &mut Vec<(f64, usize)>) {
        out.clear();
        let range_sq = range * range;
        for (i, v) in self.vertices.iter().enumerate() {
            let q = self.vertices[v.next].point;
            if left_of(v.point, q, position) < 0.0 {
                let d = dist_sq_point_segment(v.point, q, position);
                if d < range_sq {
                    out.push((d, i));
                }
            }
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
}

/// `det(b - a, c - a)`: positive when `c` is left of the line a→b.
pub fn left_of(a: DVec2, b: DVec2, c: DVec2) -> f64 {
    (a - c).perp_dot(b - a)
}

/// Squared distance from `c` to the segment a–b.
pub fn dist_sq_point_segment(a: DVec2, b: DVec2, c: DVec2) -> f64 {
    let ab = b - a;
    let len_sq = ab.length_squared();
    if len_sq <= 0.0 {
        return (c - a).length_squared();
    }
    let r = (c - a).dot(ab) / len_sq;
    if r < 0.0 {
        (c - a).length_squared()
    } else if r > 1.0 {
        (c - b).length_squared()
    } else {
        (c - (a + r * ab)).length_squared()
    }
}

/// Selects agent neighbours as RVO2 does: strictly closer than `neighbor_dist`,
/// nearest first, at most `max_neighbors`. `candidates` yields (index,
/// position); the output holds (squared distance, index), ties in input order.
pub fn select_neighbors(
    position: DVec2,
    candidates: impl Iterator<Item = (usize, DVec2)>,
    neighbor_dist: f64,
    max_neighbors: usize,
    out: &mut Vec<(f64, usize)>,
) {
    out.clear();
    if max_neighbors == 0 {
        return;
    }
    let range_sq = neighbor_dist * neighbor_dist;
    out.extend(candidates.filter_map(|(i, p)| {
        let d = (position - p).length_squared();
        (d < range_sq).then_some((d, i))
    }));
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out.truncate(max_neighbors);
}

/// Reusable buffers for [`compute_new_velocity`], so that the hot loop does
/// not allocate.
#[derive(Clone, Debug, Default)]
pub struct OrcaScratch {
    lines: Vec<Line>,
    proj_lines: Vec<Line>,
}

impl OrcaScratch {
    /// The ORCA lines of the last query (obstacle lines first).
    pub fn lines(&self) -> &[Line] {
        &self.lines
    }
}

/// Computes the new velocity of `agent` (RVO2 `Agent::computeNewVelocity`).
///
/// `neighbors` must be in the order RVO2 would hold them (nearest first, see
/// [`select_neighbors`]); `obstacle_neighbors` are vertex indices into
/// `obstacles`, nearest first (see [`Obstacles::neighbors_into`]).
pub fn compute_new_velocity(
    agent: &OrcaAgent,
    neighbors: &[OrcaNeighbor],
    obstacles: &Obstacles,
    obstacle_neighbors: &[usize],
    params: &OrcaParams,
    scratch: &mut OrcaScratch,
) -> DVec2 {
    let lines = &mut scratch.lines;
    lines.clear();
    obstacle_lines(agent, obstacles, obstacle_neighbors, params, lines);
    let num_obst_lines = lines.len();

    let inv_time_horizon = 1.0 / params.time_horizon;
    for other in neighbors {
        let relative_position = other.position - agent.position;
        let relative_velocity = agent.velocity - other.velocity;
        let dist_sq = relative_position.length_squared();
        let combined_radius = agent.radius + other.radius;
        let combined_radius_sq = combined_radius * combined_radius;

        let (direction, u) = if dist_sq > combined_radius_sq {
            // No collision.
            let w = relative_velocity - inv_time_horizon * relative_position;
            let w_length_sq = w.length_squared();
            let dot1 = w.dot(relative_position);
            if dot1 < 0.0 && dot1 * dot1 > combined_radius_sq * w_length_sq {
                // Project on cut-off circle.
                let w_length = w_length_sq.sqrt();
                let unit_w = w / w_length;
                (DVec2::new(unit_w.y, -unit_w.x), (combined_radius * inv_time_horizon - w_length) * unit_w)
            } else {
                // Project on legs.
                let leg = (dist_sq - combined_radius_sq).sqrt();
                let rp = relative_position;
                let direction = if rp.perp_dot(w) > 0.0 {
                    DVec2::new(rp.x * leg - rp.y * combined_radius, rp.x * combined_radius + rp.y * leg) / dist_sq
                } else {
                    -DVec2::new(rp.x * leg + rp.y * combined_radius, -rp.x * combined_radius + rp.y * leg) / dist_sq
                };
                let dot2 = relative_velocity.dot(direction);
                (direction, dot2 * direction - relative_velocity)
            }
        } else {
            // Collision: project on the cut-off circle of one time step.
            let inv_time_step = 1.0 / params.time_step;
            let w = relative_velocity - inv_time_step * relative_position;
            let w_length = w.length();
            let unit_w = w / w_length;
            (DVec2::new(unit_w.y, -unit_w.x), (combined_radius * inv_time_step - w_length) * unit_w)
        };
        lines.push(Line { point: agent.velocity + other.responsibility * u, direction });
    }

    let mut result = DVec2::ZERO;
    let line_fail = linear_program2(lines, agent.max_speed, agent.pref_velocity, false, &mut result);
    if line_fail < lines.len() {
        linear_program3(lines, num_obst_lines, line_fail, agent.max_speed, &mut result, &mut scratch.proj_lines);
    }
    result
}

fn obstacle_lines(agent: &OrcaAgent, obstacles: &Obstacles, obstacle_neighbors: &[usize], params: &OrcaParams, lines: &mut Vec<Line>) {
    let inv_tho = 1.0 / params.time_horizon_obst;
    let radius = agent.radius;
    let radius_sq = radius * radius;
    let verts = &obstacles.vertices;
    for &first in obstacle_neighbors {
        let mut i1 = first;
        let mut i2 = verts[i1].next;
        let mut o1 = verts[i1];
        let mut o2 = verts[i2];
        let rel1 = o1.point - agent.position;
        let rel2 = o2.point - agent.position;

        // Already covered by previously constructed obstacle lines?
        let covered = lines.iter().any(|l| {
            (inv_tho * rel1 - l.point).perp_dot(l.direction) - inv_tho * radius >= -EPSILON
                && (inv_tho * rel2 - l.point).perp_dot(l.direction) - inv_tho * radius >= -EPSILON
        });
        if covered {
            continue;
        }

        let dist_sq1 = rel1.length_squared();
        let dist_sq2 = rel2.length_squared();
        let obstacle_vector = o2.point - o1.point;
        let s = (-rel1).dot(obstacle_vector) / obstacle_vector.length_squared();
        let dist_sq_line = (-rel1 - s * obstacle_vector).length_squared();

        if s < 0.0 && dist_sq1 <= radius_sq {
            // Collision with left vertex; ignore if non-convex.
            if o1.is_convex {
                lines.push(Line { point: DVec2::ZERO, direction: DVec2::new(-rel1.y, rel1.x).normalize() });
            }
            continue;
        }
        if s > 1.0 && dist_sq2 <= radius_sq {
            // Collision with right vertex; ignore if non-convex or handled by
            // the neighbouring edge.
            if o2.is_convex && rel2.perp_dot(o2.unit_dir) >= 0.0 {
                lines.push(Line { point: DVec2::ZERO, direction: DVec2::new(-rel2.y, rel2.x).normalize() });
            }
            continue;
        }
        if (0.0..=1.0).contains(&s) && dist_sq_line <= radius_sq {
            // Collision with the edge.
            lines.push(Line { point: DVec2::ZERO, direction: -o1.unit_dir });
            continue;
        }

        // No collision: compute the legs.
        let left_leg_of = |rel: DVec2, dist_sq: f64| {
            let leg = (dist_sq - radius_sq).sqrt();
            DVec2::new(rel.x * leg - rel.y * radius, rel.x * radius + rel.y * leg) / dist_sq
        };
        let right_leg_of = |rel: DVec2, dist_sq: f64| {
            let leg = (dist_sq - radius_sq).sqrt();
            DVec2::new(rel.x * leg + rel.y * radius, -rel.x * radius + rel.y * leg) / dist_sq
        };
        let (mut left_leg, mut right_leg);
        if s < 0.0 && dist_sq_line <= radius_sq {
            // Viewed obliquely: the left vertex defines the velocity obstacle.
            if !o1.is_convex {
                continue;
            }
            i2 = i1;
            o2 = o1;
            left_leg = left_leg_of(rel1, dist_sq1);
            right_leg = right_leg_of(rel1, dist_sq1);
        } else if s > 1.0 && dist_sq_line <= radius_sq {
            // Viewed obliquely: the right vertex defines the velocity obstacle.
            if !o2.is_convex {
                continue;
            }
            i1 = i2;
            o1 = o2;
            left_leg = left_leg_of(rel2, dist_sq2);
            right_leg = right_leg_of(rel2, dist_sq2);
        } else {
            left_leg = if o1.is_convex { left_leg_of(rel1, dist_sq1) } else { -o1.unit_dir };
            right_leg = if o2.is_convex { right_leg_of(rel2, dist_sq2) } else { o1.unit_dir };
        }
        let same = i1 == i2;

        // Legs never point into a neighbouring edge at a convex vertex.
        let left_neighbor = verts[o1.prev];
        let mut left_foreign = false;
        let mut right_foreign = false;
        if o1.is_convex && left_leg.perp_dot(-left_neighbor.unit_dir) >= 0.0 {
            left_leg = -left_neighbor.unit_dir;
            left_foreign = true;
        }
        if o2.is_convex && right_leg.perp_dot(o2.unit_dir) <= 0.0 {
            right_leg = o2.unit_dir;
            right_foreign = true;
        }

        let left_cutoff = inv_tho * (o1.point - agent.position);
        let right_cutoff = inv_tho * (o2.point - agent.position);
        let cutoff_vec = right_cutoff - left_cutoff;
        let v = agent.velocity;
        let t = if same { 0.5 } else { (v - left_cutoff).dot(cutoff_vec) / cutoff_vec.length_squared() };
        let t_left = (v - left_cutoff).dot(left_leg);
        let t_right = (v - right_cutoff).dot(right_leg);

        if (t < 0.0 && t_left < 0.0) || (same && t_left < 0.0 && t_right < 0.0) {
            let unit_w = (v - left_cutoff).normalize();
            lines.push(Line { direction: DVec2::new(unit_w.y, -unit_w.x), point: left_cutoff + radius * inv_tho * unit_w });
            continue;
        }
        if t > 1.0 && t_right < 0.0 {
            let unit_w = (v - right_cutoff).normalize();
            lines.push(Line { direction: DVec2::new(unit_w.y, -unit_w.x), point: right_cutoff + radius * inv_tho * unit_w });
            continue;
        }

        let dist_sq_cutoff =
            if !(0.0..=1.0).contains(&t) || same { f64::INFINITY } else { (v - (left_cutoff + t * cutoff_vec)).length_squared() };
        let dist_sq_left = if t_left < 0.0 { f64::INFINITY } else { (v - (left_cutoff + t_left * left_leg)).length_squared() };
        let dist_sq_right = if t_right < 0.0 { f64::INFINITY } else { (v - (right_cutoff + t_right * right_leg)).length_squared() };

        let offset = |d: DVec2| radius * inv_tho * DVec2::new(-d.y, d.x);
        if dist_sq_cutoff <= dist_sq_left && dist_sq_cutoff <= dist_sq_right {
            let direction = -o1.unit_dir;
            lines.push(Line { direction, point: left_cutoff + offset(direction) });
        } else if dist_sq_left <= dist_sq_right {
            if !left_foreign {
                lines.push(Line { direction: left_leg, point: left_cutoff + offset(left_leg) });
            }
        } else if !right_foreign {
            let direction = -right_leg;
            lines.push(Line { direction, point: right_cutoff + offset(direction) });
        }
    }
}

/// RVO2 `linearProgram1`: optimum on line `line_no` subject to lines before it
/// and the speed circle; `false` when infeasible.
fn linear_program1(lines: &[Line], line_no: usize, radius: f64, opt_velocity: DVec2, direction_opt: bool, result: &mut DVec2) -> bool {
    let line = lines[line_no];
    let dot = line.point.dot(line.direction);
    let discriminant = dot * dot + radius * radius - line.point.length_squared();
    if discriminant < 0.0 {
        return false;
    }
    let sqrt_disc = discriminant.sqrt();
    let mut t_left = -dot - sqrt_disc;
    let mut t_right = -dot + sqrt_disc;

    for other in &lines[..line_no] {
        let denominator = line.direction.perp_dot(other.direction);
        let numerator = other.direction.perp_dot(line.point - other.point);
        if denominator.abs() <= EPSILON {
            if numerator < 0.0 {
                return false;
            }
            continue;
        }
        let t = numerator / denominator;
        if denominator >= 0.0 {
            t_right = t_right.min(t);
        } else {
            t_left = t_left.max(t);
        }
        if t_left > t_right {
            return false;
        }
    }

    *result = if direction_opt {
        if opt_velocity.dot(line.direction) > 0.0 { line.point + t_right * line.direction } else { line.point + t_left * line.direction }
    } else {
        let t = line.direction.dot(opt_velocity - line.point);
        let t = if t < t_left {
            t_left
        } else if t > t_right {
            t_right
        } else {
            t
        };
        line.point + t * line.direction
    };
    true
}

/// RVO2 `linearProgram2`: returns the index of the first line that could not
/// be satisfied, or `lines.len()` on success.
fn linear_program2(lines: &[Line], radius: f64, opt_velocity: DVec2, direction_opt: bool, result: &mut DVec2) -> usize {
    *result = if direction_opt {
        opt_velocity * radius
    } else if opt_velocity.length_squared() > radius * radius {
        opt_velocity.normalize() * radius
    } else {
        opt_velocity
    };
    for (i, line) in lines.iter().enumerate() {
        if line.direction.perp_dot(line.point - *result) > 0.0 {
            let temp = *result;
            if !linear_program1(lines, i, radius, opt_velocity, direction_opt, result) {
                *result = temp;
                return i;
            }
        }
    }
    lines.len()
}

/// RVO2 `linearProgram3`: minimises the maximum violation of the agent lines,
/// keeping obstacle lines hard.
fn linear_program3(lines: &[Line], num_obst_lines: usize, begin_line: usize, radius: f64, result: &mut DVec2, proj_lines: &mut Vec<Line>) {
    let mut distance = 0.0;
    for i in begin_line..lines.len() {
        let li = lines[i];
        if li.direction.perp_dot(li.point - *result) > distance {
            proj_lines.clear();
            proj_lines.extend_from_slice(&lines[..num_obst_lines]);
            for lj in &lines[num_obst_lines..i] {
                let determinant = li.direction.perp_dot(lj.direction);
                let point = if determinant.abs() <= EPSILON {
                    if li.direction.dot(lj.direction) > 0.0 {
                        continue;
                    }
                    0.5 * (li.point + lj.point)
                } else {
                    li.point + (lj.direction.perp_dot(li.point - lj.point) / determinant) * li.direction
                };
                proj_lines.push(Line { point, direction: (lj.direction - li.direction).normalize() });
            }
            let temp = *result;
            let opt = DVec2::new(-li.direction.y, li.direction.x);
            if linear_program2(proj_lines, radius, opt, true, result) < proj_lines.len() {
                // Floating-point failure: keep the previous result (as RVO2).
                *result = temp;
            }
            distance = li.direction.perp_dot(li.point - *result);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agent(p: DVec2, v: DVec2, pref: DVec2) -> OrcaAgent {
        OrcaAgent { position: p, velocity: v, radius: 0.3, max_speed: 1.0, pref_velocity: pref }
    }

    const PARAMS: OrcaParams = OrcaParams { time_step: 0.25, time_horizon: 5.0, time_horizon_obst: 5.0 };

    #[test]
    fn free_agent_keeps_preferred_velocity() {
        let mut s = OrcaScratch::default();
        let a = agent(DVec2::ZERO, DVec2::ZERO, DVec2::new(0.6, 0.0));
        let v = compute_new_velocity(&a, &[], &Obstacles::default(), &[], &PARAMS, &mut s);
        assert_eq!(v, DVec2::new(0.6, 0.0));
    }

    #[test]
    fn preferred_velocity_is_capped_at_max_speed() {
        let mut s = OrcaScratch::default();
        let a = agent(DVec2::ZERO, DVec2::ZERO, DVec2::new(3.0, 4.0));
        let v = compute_new_velocity(&a, &[], &Obstacles::default(), &[], &PARAMS, &mut s);
        assert!((v - DVec2::new(0.6, 0.8)).length() < 1e-12);
    }

    #[test]
    fn head_on_agents_deviate_to_opposite_sides() {
        let mut s = OrcaScratch::default();
        let a = agent(DVec2::ZERO, DVec2::new(1.0, 0.0), DVec2::new(1.0, 0.0));
        let b = OrcaNeighbor { position: DVec2::new(2.0, 0.05), velocity: DVec2::new(-1.0, 0.0), radius: 0.3, responsibility: 0.5 };
        let va = compute_new_velocity(&a, &[b], &Obstacles::default(), &[], &PARAMS, &mut s);
        let bb = agent(b.position, b.velocity, DVec2::new(-1.0, 0.0));
        let na = OrcaNeighbor { position: a.position, velocity: a.velocity, radius: 0.3, responsibility: 0.5 };
        let vb = compute_new_velocity(&bb, &[na], &Obstacles::default(), &[], &PARAMS, &mut s);
        assert!(va.y < 0.0 && vb.y > 0.0, "{va} {vb}");
        assert!(va.length() <= 1.0 + 1e-9 && vb.length() <= 1.0 + 1e-9);
    }

    #[test]
    fn convexity_of_processed_square() {
        let sq = vec![DVec2::new(0.0, 0.0), DVec2::new(1.0, 0.0), DVec2::new(1.0, 1.0), DVec2::new(0.0, 1.0)];
        let o = Obstacles::new(&[sq]);
        assert!(o.vertices.iter().all(|v| v.is_convex));
        assert_eq!(o.vertices[0].next, 1);
        assert_eq!(o.vertices[0].prev, 3);
        let mut out = Vec::new();
        // Below the square only the bottom edge faces the agent.
        o.neighbors_into(DVec2::new(0.5, -1.0), 10.0, &mut out);
        assert_eq!(out.iter().map(|x| x.1).collect::<Vec<_>>(), vec![0]);
    }

    #[test]
    fn neighbor_selection_is_nearest_first_and_capped() {
        let mut out = Vec::new();
        let c = [DVec2::new(3.0, 0.0), DVec2::new(1.0, 0.0), DVec2::new(20.0, 0.0), DVec2::new(2.0, 0.0)];
        select_neighbors(DVec2::ZERO, c.iter().copied().enumerate(), 10.0, 2, &mut out);
        assert_eq!(out.iter().map(|x| x.1).collect::<Vec<_>>(), vec![1, 3]);
    }
}
