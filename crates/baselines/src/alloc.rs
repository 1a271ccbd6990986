//! Task allocators: which POI a robot visits next.

use hsam_sim::Env;
use pathfinding::kuhn_munkres::kuhn_munkres_min;
use pathfinding::matrix::Matrix;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// ChaCha stream of controller randomness (the env uses stream 0).
pub const STREAM_CONTROLLER: u64 = 1;

/// An allocation rule; each robot needing a decision gets `Some(poi)` or
/// `None` (nothing left for it).
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Allocator {
    /// Random balanced allocation (the paper's RTA): POIs shuffled with the
    /// controller seed and dealt round-robin, robot i visits its share in the
    /// dealt order; a robot whose share is done idles.
    Rta { queues: Vec<Vec<usize>> },
    /// Nearest unclaimed POI: robots needing a decision choose in index order,
    /// each the nearest unvisited POI not currently targeted by another robot
    /// (ties: lower POI index); with every remaining POI claimed, it idles.
    Greedy,
    /// Hungarian assignment: the robots needing a decision together are
    /// matched to the unvisited POIs no other robot targets so that the
    /// summed robot–POI distance is least (Kuhn–Munkres on distances in
    /// millimetres); with more deciding robots than such POIs the unmatched
    /// ones idle. With one robot deciding it is Greedy's choice; it differs
    /// when several decide on one step (the start, reallocation triggers).
    Hungarian,
}

impl Allocator {
    pub fn rta() -> Self {
        Self::Rta { queues: Vec::new() }
    }

    pub fn reset(&mut self, env: &Env, seed: u64) {
        if let Self::Rta { queues } = self {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(STREAM_CONTROLLER);
            let mut order: Vec<usize> = (0..env.pois().len()).collect();
            order.shuffle(&mut rng);
            let n = env.robots().len();
            *queues = vec![Vec::new(); n];
            for (k, poi) in order.into_iter().enumerate() {
                queues[k % n].push(poi);
            }
            // Visit in dealt order: pop from the back.
            for q in queues.iter_mut() {
                q.reverse();
            }
        }
    }

    /// Writes a target for every robot that needs a decision.
    pub fn assign(&mut self, env: &Env, targets: &mut [Option<usize>]) {
        match self {
            Self::Rta { queues } => {
                for i in env.needs_decision() {
                    let q = &mut queues[i];
                    while q.last().is_some_and(|&p| env.pois()[p].visited_by.is_some()) {
                        q.pop();
                    }
                    targets[i] = q.last().copied();
                }
            }
            Self::Greedy => {
                let deciding: Vec<usize> = env.needs_decision().collect();
                for i in deciding {
                    let me = env.robots()[i].position;
                    let claimed = |p: usize, targets: &[Option<usize>]| {
                        env.robots().iter().enumerate().any(|(j, r)| j != i && (r.target == Some(p) || targets[j] == Some(p)))
                    };
                    let best = env
                        .unvisited()
                        .filter(|&p| !claimed(p, targets))
                        .map(|p| (me.distance(env.pois()[p].position), p))
                        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                    targets[i] = best.map(|b| b.1);
                }
            }
            Self::Hungarian => {
                let deciding: Vec<usize> = env.needs_decision().collect();
                let free: Vec<usize> = env
                    .unvisited()
                    .filter(|&p| !env.robots().iter().enumerate().any(|(j, r)| !deciding.contains(&j) && r.target == Some(p)))
                    .collect();
                for (i, p) in hungarian(env, &deciding, &free) {
                    targets[i] = p;
                }
            }
        }
    }
}

/// The least-total-distance matching of robots `robots` to POIs `pois`:
/// `(robot, Some(poi))`, or `(robot, None)` for robots left over.
fn hungarian(env: &Env, robots: &[usize], pois: &[usize]) -> Vec<(usize, Option<usize>)> {
    if robots.is_empty() {
        return Vec::new();
    }
    if pois.is_empty() {
        return robots.iter().map(|&i| (i, None)).collect();
    }
    // Millimetres: exact enough for any world that fits in an i64. Another
    // deciding robot's current target (a reallocation) stays its own: robots
    // decide in index order, so taking it could not be legal.
    let taken = |i: usize, p: usize| robots.iter().any(|&j| j != i && env.robots()[j].target == Some(p));
    let cost = |i: usize, p: usize| {
        if taken(i, p) { INFEASIBLE } else { (env.robots()[i].position.distance(env.pois()[p].position) * 1000.0).round() as i64 }
    };
    let pairs: Vec<(usize, usize)> = if robots.len() <= pois.len() {
        let m = Matrix::from_fn(robots.len(), pois.len(), |(r, c)| cost(robots[r], pois[c]));
        kuhn_munkres_min(&m).1.into_iter().enumerate().collect()
    } else {
        let m = Matrix::from_fn(pois.len(), robots.len(), |(r, c)| cost(robots[c], pois[r]));
        kuhn_munkres_min(&m).1.into_iter().enumerate().map(|(c, r)| (r, c)).collect()
    };
    let mut out: Vec<(usize, Option<usize>)> = robots.iter().map(|&i| (i, None)).collect();
    for (r, c) in pairs {
        if cost(robots[r], pois[c]) < INFEASIBLE {
            out[r].1 = Some(pois[c]);
        }
    }
    out
}

/// The cost of a pairing that is not allowed (more than any real distance).
const INFEASIBLE: i64 = 1 << 40;
