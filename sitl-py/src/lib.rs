//! Python bindings of the simulator: the vectorised environment and the task contract.
//!
//! ```python
//! import swarmpilot_sitl as sim
//! env = sim.VecEnv(scenes=["forest", "urban"], densities=[25, 50], num_envs=16, drones=8, seed=1)
//! obs = env.reset()                      # float32 [M*N, 1+n, D]
//! obs, reward, terms, terminated, truncated, active, env_done = env.step(actions)  # actions [M*N, 3]
//! ```
//! The arrays returned by `reset`/`step` are owned by the environment and overwritten by the
//! next call (one copy from the simulator's buffers per step, no allocation); copy them to
//! keep them. Errors from the simulator become `ValueError` with its message.

use std::sync::Arc;

use ::swarmpilot_sitl::env::SceneSource;
use ::swarmpilot_sitl::geometry::Arena;
use ::swarmpilot_sitl::scene::SceneKind;
use ::swarmpilot_sitl::task::{DroneEpisode, RewardTerms, TASK_VERSION, TaskConfig};
use numpy::{
    AllowTypeChange, PyArray1, PyArray2, PyArray3, PyArrayLike2, PyArrayMethods,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

fn err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn to_py(py: Python<'_>, v: &serde_json::Value) -> PyResult<Py<PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None(),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any().unbind(),
        Value::Number(n) => match (n.as_i64(), n.as_f64()) {
            (Some(i), _) => i.into_pyobject(py)?.into_any().unbind(),
            (None, Some(f)) => f.into_pyobject(py)?.into_any().unbind(),
            _ => py.None(),
        },
        Value::String(s) => s.into_pyobject(py)?.into_any().unbind(),
        Value::Array(a) => {
            let l = PyList::empty(py);
            for x in a {
                l.append(to_py(py, x)?)?;
            }
            l.into_any().unbind()
        }
        Value::Object(o) => {
            let d = PyDict::new(py);
            for (k, x) in o {
                d.set_item(k, to_py(py, x)?)?;
            }
            d.into_any().unbind()
        }
    })
}

fn parse_task(task: Option<&str>) -> PyResult<TaskConfig> {
    match task {
        None => Ok(TaskConfig::default()),
        Some(t) => {
            let task: TaskConfig = toml::from_str(t).map_err(|e| err(format!("task: {e}")))?;
            task.validate()
                .map_err(|(field, problem)| err(format!("task: {field}: {problem}")))?;
            Ok(task)
        }
    }
}

fn layout_value(task: &TaskConfig) -> serde_json::Value {
    let l = task.layout();
    serde_json::json!({
        "task_version": TASK_VERSION,
        "tokens": task.tokens(),
        "neighbours": task.neighbours,
        "token_width": l.width(),
        "history": task.history,
        "rays": task.sensor.rays(),
        "fields": l.fields(),
        "reward_terms": RewardTerms::NAMES,
        "action_dim": 3,
        "policy_dt": task.policy_dt,
        "max_speed_h": task.max_speed_h,
        "max_speed_v": task.max_speed_v,
    })
}

/// The task contract's layout as a dict (version, shapes, fields with offsets and units).
#[pyfunction]
#[pyo3(signature = (task=None))]
fn task_layout(py: Python<'_>, task: Option<&str>) -> PyResult<Py<PyAny>> {
    to_py(py, &layout_value(&parse_task(task)?))
}

/// M environments x N drones stepped as one batch.
#[pyclass]
struct VecEnv {
    inner: ::swarmpilot_sitl::vec_env::VecEnv,
    task: TaskConfig,
    obs: Py<PyArray3<f32>>,
    final_obs: Py<PyArray3<f32>>,
    reward: Py<PyArray1<f32>>,
    terms: Py<PyArray2<f32>>,
    terminated: Py<PyArray1<bool>>,
    truncated: Py<PyArray1<bool>>,
    active: Py<PyArray1<bool>>,
    env_done: Py<PyArray1<bool>>,
    actions: Vec<f32>,
}

fn kind(s: &str) -> PyResult<SceneKind> {
    s.parse::<SceneKind>().map_err(err)
}

fn share(d: f64) -> PyResult<f32> {
    swarmpilot_sitl::scene::density_share(d).map_err(err)
}

/// Why the returned buffer `name` cannot take the next step's values: the caller holds a
/// view of it (as this step's actions) or made it read-only.
fn buffer_error(name: &str, e: impl std::fmt::Display) -> PyErr {
    err(format!(
        "{name}: the array the environment returned cannot be written ({e}); pass a copy \
         (e.g. actions.copy()) and keep the returned arrays writeable"
    ))
}

fn copy_f32<D: numpy::ndarray::Dimension>(
    py: Python<'_>,
    name: &str,
    dst: &Py<numpy::PyArray<f32, D>>,
    src: &[f32],
) -> PyResult<()> {
    let b = dst.bind(py);
    let mut w = b.try_readwrite().map_err(|e| buffer_error(name, e))?;
    w.as_slice_mut().map_err(err)?.copy_from_slice(src);
    Ok(())
}

fn copy_flag(py: Python<'_>, name: &str, dst: &Py<PyArray1<bool>>, src: &[u8]) -> PyResult<()> {
    let b = dst.bind(py);
    let mut w = b.try_readwrite().map_err(|e| buffer_error(name, e))?;
    for (d, s) in w.as_slice_mut().map_err(err)?.iter_mut().zip(src) {
        *d = *s != 0;
    }
    Ok(())
}

impl VecEnv {
    /// Refuses a step or reset whose results could not be copied out: a returned buffer
    /// the caller made read-only or holds borrowed.
    fn writeable(&self, py: Python<'_>) -> PyResult<()> {
        a_writeable(py, "obs", &self.obs)?;
        a_writeable(py, "final_obs", &self.final_obs)?;
        a_writeable(py, "reward", &self.reward)?;
        a_writeable(py, "terms", &self.terms)?;
        let flags = [
            ("terminated", &self.terminated),
            ("truncated", &self.truncated),
            ("active", &self.active),
            ("env_done", &self.env_done),
        ];
        for (name, a) in flags {
            a_writeable(py, name, a)?;
        }
        Ok(())
    }
}

/// Refuses `a` (named `name`) if it cannot be borrowed for writing.
fn a_writeable<T: numpy::Element, D: numpy::ndarray::Dimension>(
    py: Python<'_>,
    name: &str,
    a: &Py<numpy::PyArray<T, D>>,
) -> PyResult<()> {
    a.bind(py)
        .try_readwrite()
        .map(drop)
        .map_err(|e| buffer_error(name, e))
}

/// A scene file's source for `drones` drones: its own (which must be as many), or drones
/// placed on it every episode (refused here, naming the file, where the first cannot be).
fn scene_file_source(
    path: &std::path::Path,
    scene: Arc<::swarmpilot_sitl::scene::Scene>,
    drones: usize,
    seed: u64,
) -> PyResult<SceneSource> {
    let m = scene.drones();
    if m == 0 {
        ::swarmpilot_sitl::scene::place_drones(&scene, drones, seed)
            .map_err(|e| err(format!("{}: {e}", path.display())))?;
        return Ok(SceneSource::Placed(scene));
    }
    if m != drones {
        return Err(err(format!(
            "{}: the scene places {m} drones, the environment has {drones}",
            path.display()
        )));
    }
    Ok(SceneSource::Fixed(scene))
}

#[pymethods]
impl VecEnv {
    /// `scenes` x `densities` are spread over the `num_envs` environments round-robin, so
    /// every batch co-trains on all combinations. Densities below 1 are shares (0.25), 1 and
    /// above percents (25). `task` is TOML overriding `TaskConfig` fields (e.g. "max_steps = 300").
    #[new]
    #[pyo3(signature = (scenes, densities, num_envs, drones, seed=0, parallel=true, task=None, arena=100.0, episodes_per_scene=1, scene_files=Vec::new()))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        scenes: Vec<String>,
        densities: Vec<f64>,
        num_envs: usize,
        drones: usize,
        seed: u64,
        parallel: bool,
        task: Option<&str>,
        arena: f32,
        episodes_per_scene: u32,
        scene_files: Vec<std::path::PathBuf>,
    ) -> PyResult<Self> {
        if (scenes.is_empty() && scene_files.is_empty()) || num_envs == 0 {
            return Err(err(
                "need at least one scene (or scene file) and one environment",
            ));
        }
        if !scenes.is_empty() && densities.is_empty() {
            return Err(err("need at least one density for the generated scenes"));
        }
        if episodes_per_scene == 0 {
            return Err(err("episodes_per_scene: use 1 or more"));
        }
        let task = parse_task(task)?;
        let mut combos = Vec::new();
        // A user's maps, through the core's one loader (its errors name file, line and
        // field): their own drones, or drones placed on them every episode.
        for path in &scene_files {
            let scene = Arc::new(::swarmpilot_sitl::scene::file::load(path).map_err(err)?);
            combos.push(scene_file_source(path, scene, drones, seed)?);
        }
        for s in &scenes {
            for &d in &densities {
                combos.push(SceneSource::Generated {
                    kind: kind(s)?,
                    density: share(d)?,
                    arena: Arena::square(arena),
                    episodes_per_scene,
                });
            }
        }
        ::swarmpilot_sitl::vec_env::check_size(num_envs, drones).map_err(err)?;
        let sources = (0..num_envs)
            .map(|i| combos[i % combos.len()].clone())
            .collect();
        let t = task.clone();
        let inner = py
            .detach(move || {
                ::swarmpilot_sitl::vec_env::VecEnv::new(t, drones, sources, seed, parallel)
            })
            .map_err(err)?;
        let a = num_envs * drones;
        let (tok, w) = (task.tokens(), task.layout().width());
        let env = Self {
            obs: PyArray3::zeros(py, [a, tok, w], false).unbind(),
            final_obs: PyArray3::zeros(py, [a, tok, w], false).unbind(),
            reward: PyArray1::zeros(py, a, false).unbind(),
            terms: PyArray2::zeros(py, [a, RewardTerms::COUNT], false).unbind(),
            terminated: PyArray1::from_vec(py, vec![false; a]).unbind(),
            truncated: PyArray1::from_vec(py, vec![false; a]).unbind(),
            active: PyArray1::from_vec(py, vec![false; a]).unbind(),
            env_done: PyArray1::from_vec(py, vec![false; num_envs]).unbind(),
            actions: vec![0.0; a * 3],
            inner,
            task,
        };
        copy_f32(py, "obs", &env.obs, &env.inner.obs)?;
        Ok(env)
    }

    /// Starts new episodes everywhere (no records) and returns the observation.
    fn reset(&mut self, py: Python<'_>) -> PyResult<Py<PyArray3<f32>>> {
        self.writeable(py)?;
        let inner = &mut self.inner;
        py.detach(|| inner.reset()).map_err(err)?;
        copy_f32(py, "obs", &self.obs, &self.inner.obs)?;
        Ok(self.obs.clone_ref(py))
    }

    /// Steps with `actions` (float32 [M*N, 3], in [-1, 1]); returns
    /// `(obs, reward, terms, terminated, truncated, active, env_done)`.
    #[allow(clippy::type_complexity)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyArrayLike2<'_, f32, AllowTypeChange>,
    ) -> PyResult<(
        Py<PyArray3<f32>>,
        Py<PyArray1<f32>>,
        Py<PyArray2<f32>>,
        Py<PyArray1<bool>>,
        Py<PyArray1<bool>>,
        Py<PyArray1<bool>>,
        Py<PyArray1<bool>>,
    )> {
        let shape = actions.shape();
        let a = self.inner.num_envs() * self.inner.drones();
        if shape != [a, 3] {
            return Err(err(format!(
                "actions: expected shape ({a}, 3), got {shape:?}"
            )));
        }
        match actions.as_slice() {
            Ok(s) => self.actions.copy_from_slice(s),
            Err(_) => {
                for (d, s) in self.actions.iter_mut().zip(actions.as_array().iter()) {
                    *d = *s;
                }
            }
        }
        // Copied: a view of our own buffers (obs[:, 0, :3]) may be written below.
        drop(actions);
        // Every buffer checked before the step, so a refusal leaves state and arrays agreeing.
        self.writeable(py)?;
        let (inner, acts) = (&mut self.inner, &self.actions);
        py.detach(|| inner.step(acts)).map_err(err)?;
        copy_f32(py, "obs", &self.obs, &self.inner.obs)?;
        copy_f32(py, "reward", &self.reward, &self.inner.reward)?;
        copy_f32(py, "terms", &self.terms, &self.inner.terms)?;
        copy_flag(py, "terminated", &self.terminated, &self.inner.terminated)?;
        copy_flag(py, "truncated", &self.truncated, &self.inner.truncated)?;
        copy_flag(py, "active", &self.active, &self.inner.active)?;
        copy_flag(py, "env_done", &self.env_done, &self.inner.env_done)?;
        if self.inner.env_done.iter().any(|&d| d != 0) {
            copy_f32(py, "final_obs", &self.final_obs, &self.inner.final_obs)?;
        }
        Ok((
            self.obs.clone_ref(py),
            self.reward.clone_ref(py),
            self.terms.clone_ref(py),
            self.terminated.clone_ref(py),
            self.truncated.clone_ref(py),
            self.active.clone_ref(py),
            self.env_done.clone_ref(py),
        ))
    }

    /// Last observation of the episodes that ended on the last step (valid for the agents
    /// of environments flagged in `env_done`).
    #[getter]
    fn final_obs(&self, py: Python<'_>) -> Py<PyArray3<f32>> {
        self.final_obs.clone_ref(py)
    }

    /// Records (dicts) of drone episodes finished since the last call.
    fn episodes(&mut self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let mut eps: Vec<DroneEpisode> = Vec::new();
        self.inner.drain_episodes(&mut eps);
        let v = serde_json::to_value(&eps).map_err(err)?;
        to_py(py, &v)
    }

    /// The task contract layout of this environment.
    fn layout(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        to_py(py, &layout_value(&self.task))
    }

    /// M.
    #[getter]
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }

    /// N.
    #[getter]
    fn drones(&self) -> usize {
        self.inner.drones()
    }

    /// M * N.
    #[getter]
    fn num_agents(&self) -> usize {
        self.inner.num_envs() * self.inner.drones()
    }

    /// `(1 + n, D)`.
    #[getter]
    fn obs_shape(&self) -> (usize, usize) {
        (self.task.tokens(), self.task.layout().width())
    }

    /// The task contract version.
    #[getter]
    fn task_version(&self) -> u32 {
        TASK_VERSION
    }
}

#[pymodule]
#[pyo3(name = "swarmpilot_sitl")]
fn py_swarmpilot_sitl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("TASK_VERSION", TASK_VERSION)?;
    m.add("REWARD_TERMS", RewardTerms::NAMES.to_vec())?;
    m.add_function(wrap_pyfunction!(task_layout, m)?)?;
    m.add_class::<VecEnv>()?;
    Ok(())
}
