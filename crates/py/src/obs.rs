//! Observations as flat buffers for numpy: every robot of every env, stacked,
//! in `hsam_sim::obs`'s layout (metres, m/s, ego frame), plus the target mask
//! of the Python action space and the global state.

use hsam_sim::Env;
use hsam_sim::obs::{HUMAN_FEATURES, ObsLayout, Observation, POI_FEATURES, global_state_into, observe_into};
use numpy::ndarray::{ArrayViewD, IxDyn};
use numpy::{Element, PyArray1, PyArrayMethods, ToPyArray};
use pyo3::exceptions::PyRuntimeError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Sizes of one robot's arrays.
#[derive(Clone, Copy, Debug)]
pub struct Sizes {
    pub layout: ObsLayout,
    pub robots: usize,
}

impl Sizes {
    pub fn new(env: &Env) -> Self {
        Self { layout: ObsLayout::new(env.config()), robots: env.robots().len() }
    }
    fn robot_rows(&self) -> usize {
        self.layout.history * self.layout.robot_capacity * self.layout.robot_features()
    }
    fn robot_mask(&self) -> usize {
        self.layout.history * self.layout.robot_capacity
    }
    fn human_rows(&self) -> usize {
        self.layout.history * self.layout.human_capacity * HUMAN_FEATURES
    }
    fn human_mask(&self) -> usize {
        self.layout.history * self.layout.human_capacity
    }
    fn poi_rows(&self) -> usize {
        self.layout.poi_capacity * POI_FEATURES
    }
    /// Entries of the target mask: one per POI slot, then "keep".
    pub fn targets(&self) -> usize {
        self.layout.poi_capacity + 1
    }
}

/// Masks go to Python as int8 (gymnasium's `MultiBinary`).
fn copy_mask(out: &mut [i8], mask: &[bool]) {
    for (o, &m) in out.iter_mut().zip(mask) {
        *o = i8::from(m);
    }
}

/// Observations of `envs` envs × `robots` robots, and their global states.
pub struct ObsBuf {
    sizes: Sizes,
    envs: usize,
    robots: Vec<f32>,
    robot_mask: Vec<i8>,
    humans: Vec<f32>,
    human_mask: Vec<i8>,
    pois: Vec<f32>,
    poi_mask: Vec<i8>,
    action_mask: Vec<i8>,
    needs_decision: Vec<bool>,
    state: Vec<f32>,
}

/// One env's part of an [`ObsBuf`].
pub struct ObsChunk<'a> {
    robots: &'a mut [f32],
    robot_mask: &'a mut [i8],
    humans: &'a mut [f32],
    human_mask: &'a mut [i8],
    pois: &'a mut [f32],
    poi_mask: &'a mut [i8],
    action_mask: &'a mut [i8],
    needs_decision: &'a mut [bool],
    state: &'a mut [f32],
}

impl ObsBuf {
    pub fn new(sizes: Sizes, envs: usize) -> Self {
        let n = envs * sizes.robots;
        Self {
            sizes,
            envs,
            robots: vec![0.0; n * sizes.robot_rows()],
            robot_mask: vec![0; n * sizes.robot_mask()],
            humans: vec![0.0; n * sizes.human_rows()],
            human_mask: vec![0; n * sizes.human_mask()],
            pois: vec![0.0; n * sizes.poi_rows()],
            poi_mask: vec![0; n * sizes.layout.poi_capacity],
            action_mask: vec![0; n * sizes.targets()],
            needs_decision: vec![false; n],
            state: vec![0.0; envs * sizes.layout.state_len()],
        }
    }

    /// One chunk per env, in env order.
    pub fn chunks(&mut self) -> Vec<ObsChunk<'_>> {
        let s = self.sizes;
        let r = s.robots;
        // `max(1)`: an empty array (no pedestrians) has no chunks, and each env gets `[]`.
        let mut robots = self.robots.chunks_mut((r * s.robot_rows()).max(1));
        let mut robot_mask = self.robot_mask.chunks_mut((r * s.robot_mask()).max(1));
        let mut humans = self.humans.chunks_mut((r * s.human_rows()).max(1));
        let mut human_mask = self.human_mask.chunks_mut((r * s.human_mask()).max(1));
        let mut pois = self.pois.chunks_mut((r * s.poi_rows()).max(1));
        let mut poi_mask = self.poi_mask.chunks_mut((r * s.layout.poi_capacity).max(1));
        let mut action_mask = self.action_mask.chunks_mut((r * s.targets()).max(1));
        let mut needs = self.needs_decision.chunks_mut(r.max(1));
        let mut state = self.state.chunks_mut(s.layout.state_len().max(1));
        (0..self.envs)
            .map(|_| ObsChunk {
                robots: robots.next().unwrap_or_default(),
                robot_mask: robot_mask.next().unwrap_or_default(),
                humans: humans.next().unwrap_or_default(),
                human_mask: human_mask.next().unwrap_or_default(),
                pois: pois.next().unwrap_or_default(),
                poi_mask: poi_mask.next().unwrap_or_default(),
                action_mask: action_mask.next().unwrap_or_default(),
                needs_decision: needs.next().unwrap_or_default(),
                state: state.next().unwrap_or_default(),
            })
            .collect()
    }

    /// Copies this one-env buffer into `out` (an env's chunk of a buffer of the same sizes).
    pub fn copy_into(&self, out: ObsChunk<'_>) {
        out.robots.copy_from_slice(&self.robots);
        out.robot_mask.copy_from_slice(&self.robot_mask);
        out.humans.copy_from_slice(&self.humans);
        out.human_mask.copy_from_slice(&self.human_mask);
        out.pois.copy_from_slice(&self.pois);
        out.poi_mask.copy_from_slice(&self.poi_mask);
        out.action_mask.copy_from_slice(&self.action_mask);
        out.needs_decision.copy_from_slice(&self.needs_decision);
        out.state.copy_from_slice(&self.state);
    }

    /// The arrays as a dict of numpy arrays shaped `lead + per-robot shape`
    /// (`lead` = `[robots]` or `[envs, robots]`), the decision flags shaped
    /// `lead`, and the global states shaped `lead[..-1] + [state_len]`.
    pub fn into_py<'py>(self, py: Python<'py>, lead: &[usize]) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let l = self.sizes.layout;
        let [robots, robot_mask, humans, human_mask, pois, poi_mask, action_mask] = robot_shapes(&l);
        let shape = |rest: &[usize]| -> Vec<usize> { lead.iter().chain(rest).copied().collect() };
        let d = PyDict::new(py);
        d.set_item("robots", PyArray1::from_vec(py, self.robots).reshape(shape(&robots))?)?;
        d.set_item("robot_mask", PyArray1::from_vec(py, self.robot_mask).reshape(shape(&robot_mask))?)?;
        d.set_item("humans", PyArray1::from_vec(py, self.humans).reshape(shape(&humans))?)?;
        d.set_item("human_mask", PyArray1::from_vec(py, self.human_mask).reshape(shape(&human_mask))?)?;
        d.set_item("pois", PyArray1::from_vec(py, self.pois).reshape(shape(&pois))?)?;
        d.set_item("poi_mask", PyArray1::from_vec(py, self.poi_mask).reshape(shape(&poi_mask))?)?;
        d.set_item("action_mask", PyArray1::from_vec(py, self.action_mask).reshape(shape(&action_mask))?)?;
        let needs = PyArray1::from_vec(py, self.needs_decision).reshape(shape(&[]))?.into_any();
        let state_lead = &lead[..lead.len().saturating_sub(1)];
        let state_shape: Vec<usize> = state_lead.iter().copied().chain([l.state_len()]).collect();
        let state = PyArray1::from_vec(py, self.state).reshape(state_shape)?.into_any();
        Ok((d, needs, state))
    }

    /// Robot `i`'s observation in a one-env buffer as `hsam.parallel_env`
    /// gives it: a dict of fresh arrays, each shaped like one robot's
    /// observation space (the same keys, dtypes and values as row `i` of
    /// [`ObsBuf::into_py`]'s arrays).
    pub fn robot_dict<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let s = self.sizes;
        let [robots, robot_mask, humans, human_mask, pois, poi_mask, action_mask] = robot_shapes(&s.layout);
        let d = PyDict::new(py);
        d.set_item(intern!(py, "robots"), row_array(py, &self.robots, i, &robots)?)?;
        d.set_item(intern!(py, "robot_mask"), row_array(py, &self.robot_mask, i, &robot_mask)?)?;
        d.set_item(intern!(py, "humans"), row_array(py, &self.humans, i, &humans)?)?;
        d.set_item(intern!(py, "human_mask"), row_array(py, &self.human_mask, i, &human_mask)?)?;
        d.set_item(intern!(py, "pois"), row_array(py, &self.pois, i, &pois)?)?;
        d.set_item(intern!(py, "poi_mask"), row_array(py, &self.poi_mask, i, &poi_mask)?)?;
        d.set_item(intern!(py, "action_mask"), row_array(py, &self.action_mask, i, &action_mask)?)?;
        Ok(d)
    }

    /// Each robot's decision flag (env-major).
    pub fn needs_decision(&self) -> &[bool] {
        &self.needs_decision
    }

    /// The global states, `state_len` per env.
    pub fn state(&self) -> &[f32] {
        &self.state
    }
}

/// One robot's array shapes, in the order of the observation dict's keys.
fn robot_shapes(l: &ObsLayout) -> [Vec<usize>; 7] {
    [
        vec![l.history, l.robot_capacity, l.robot_features()],
        vec![l.history, l.robot_capacity],
        vec![l.history, l.human_capacity, HUMAN_FEATURES],
        vec![l.history, l.human_capacity],
        vec![l.poi_capacity, POI_FEATURES],
        vec![l.poi_capacity],
        vec![l.poi_capacity + 1],
    ]
}

/// Row `i` of `data` (rows of `shape`'s size, stacked) as a fresh array of `shape`.
fn row_array<'py, T: Element + Copy>(py: Python<'py>, data: &[T], i: usize, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    let n: usize = shape.iter().product();
    let row = data.get(i * n..(i + 1) * n).ok_or_else(|| PyRuntimeError::new_err(format!("observation row {i} is outside the buffer")))?;
    let view = ArrayViewD::from_shape(IxDyn(shape), row).map_err(|e| PyRuntimeError::new_err(format!("observation row {i}: {e}")))?;
    Ok(view.to_pyarray(py).into_any())
}

/// Per-env scratch for [`write`].
#[derive(Default)]
pub struct Scratch {
    obs: Option<Observation>,
    state: Vec<f32>,
}

/// Writes every robot's observation of `env`, its target mask and the
/// global state into `out`. The target mask (`[poi slots + 1]`) is what the
/// robot may choose this step: a legal POI (`hsam_sim::obs`'s action mask)
/// only when it needs a decision, and always the last entry, "keep".
pub fn write(env: &Env, sizes: &Sizes, scratch: &mut Scratch, out: ObsChunk<'_>) {
    let l = &sizes.layout;
    let obs = scratch.obs.get_or_insert_with(|| Observation::new(l));
    let (rr, rm, hr, hm, pr, pc, t) =
        (sizes.robot_rows(), sizes.robot_mask(), sizes.human_rows(), sizes.human_mask(), sizes.poi_rows(), l.poi_capacity, sizes.targets());
    for i in 0..sizes.robots {
        observe_into(env, l, i, obs);
        out.robots[i * rr..(i + 1) * rr].copy_from_slice(&obs.robots);
        copy_mask(&mut out.robot_mask[i * rm..(i + 1) * rm], &obs.robot_mask);
        out.humans[i * hr..(i + 1) * hr].copy_from_slice(&obs.humans);
        copy_mask(&mut out.human_mask[i * hm..(i + 1) * hm], &obs.human_mask);
        out.pois[i * pr..(i + 1) * pr].copy_from_slice(&obs.pois);
        copy_mask(&mut out.poi_mask[i * pc..(i + 1) * pc], &obs.poi_mask);
        let targets = &mut out.action_mask[i * t..(i + 1) * t];
        for (m, &legal) in targets.iter_mut().zip(&obs.action_mask) {
            *m = i8::from(obs.needs_decision && legal);
        }
        targets[pc] = 1;
        out.needs_decision[i] = obs.needs_decision;
    }
    global_state_into(env, l, &mut scratch.state);
    out.state.copy_from_slice(&scratch.state);
}
