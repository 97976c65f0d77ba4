//! [`EnvVec`]: N environments of one task stepped with one call, filling preallocated
//! struct-of-arrays buffers.
//!
//! Invariants: after `reset` or `step`, row `i` of every buffer in [`StepBuffers`] holds env
//! `i`'s latest step. An env whose previous step had `is_last` is reset by the next `step`
//! (its action is ignored), so its row then holds an `is_first` step — the convention the
//! world model's `is_first` input expects. Env `i` is seeded with `seed + i`.

use std::collections::BTreeMap;

use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyDictMethods};

use crate::python::import_hrl_envs;
use crate::EnvError;

/// Shape of every image: height, width, channels (HWC, u8).
pub const IMAGE_SHAPE: [usize; 3] = [64, 64, 3];
/// Bytes of one image.
pub const IMAGE_BYTES: usize = IMAGE_SHAPE[0] * IMAGE_SHAPE[1] * IMAGE_SHAPE[2];

/// Which task to build, as passed to `hrl_envs.make(name, mode, seed, action_repeat, **params)`.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvSpec {
    pub name: String,
    /// "train" or "eval".
    pub mode: String,
    pub seed: u64,
    pub action_repeat: u32,
    pub params: BTreeMap<String, f64>,
    /// A navigation task's `layout` parameter (a text grid); None: the task's own.
    pub layout: Option<String>,
}

impl EnvSpec {
    /// A train-mode spec with default parameters and action repeat 1.
    pub fn train(name: &str, seed: u64) -> Self {
        EnvSpec {
            name: name.to_string(),
            mode: "train".to_string(),
            seed,
            action_repeat: 1,
            params: BTreeMap::new(),
            layout: None,
        }
    }
}

/// The latest step of every env, struct-of-arrays (row `i` = env `i`).
#[derive(Clone, Debug, Default)]
pub struct StepBuffers {
    /// `[N, 64, 64, 3]` u8.
    pub image: Vec<u8>,
    /// `[N, P]` f32 (empty when the task has no proprioception).
    pub proprio: Vec<f32>,
    /// `[N]`: reward received on arriving at this step (0 on `is_first`).
    pub reward: Vec<f32>,
    pub is_first: Vec<u8>,
    pub is_last: Vec<u8>,
    pub is_terminal: Vec<u8>,
    /// Task parameters of each env's current episode (refreshed on `is_first`).
    pub task_params: Vec<BTreeMap<String, f64>>,
    /// Per-episode metrics of each env's last finished episode (refreshed on `is_last`).
    pub metrics: Vec<BTreeMap<String, f64>>,
    /// The floor plan and torso path of each env's last finished episode, for tasks that
    /// have one (navigation; refreshed on `is_last`, `None` for the others).
    pub top_down: Vec<Option<TopDown>>,
}

/// A finished navigation episode seen from above, in world coordinates (metres): what a
/// top-down trajectory plot draws.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TopDown {
    /// The torso's `[x, y]` after reset and after every env step.
    pub path: Vec<[f32; 2]>,
    /// Every target's `[x, y]`, in the order they appeared (re-spawns add one).
    pub targets: Vec<[f32; 2]>,
    /// Wall boxes `[center_x, center_y, half_x, half_y]`.
    pub walls: Vec<[f32; 4]>,
}

impl StepBuffers {
    fn new(num_envs: usize, proprio_size: usize) -> Self {
        StepBuffers {
            image: vec![0; num_envs * IMAGE_BYTES],
            proprio: vec![0.0; num_envs * proprio_size],
            reward: vec![0.0; num_envs],
            is_first: vec![0; num_envs],
            is_last: vec![0; num_envs],
            is_terminal: vec![0; num_envs],
            task_params: vec![BTreeMap::new(); num_envs],
            metrics: vec![BTreeMap::new(); num_envs],
            top_down: vec![None; num_envs],
        }
    }

    /// The image of env `i`.
    pub fn image_of(&self, i: usize) -> &[u8] {
        &self.image[i * IMAGE_BYTES..(i + 1) * IMAGE_BYTES]
    }
}

/// N `hrl_envs` environments of one task.
pub struct EnvVec {
    envs: Vec<Py<PyAny>>,
    spec: EnvSpec,
    action_size: usize,
    proprio_size: usize,
    episode_length: usize,
    /// Env `i` must be reset before its next step (its last step had `is_last`, or it was
    /// never reset).
    needs_reset: Vec<bool>,
    reset_once: bool,
    buffers: StepBuffers,
}

impl EnvVec {
    /// Builds `num_envs` envs of `spec.name`; env `i` gets seed `spec.seed + i`.
    pub fn new(spec: &EnvSpec, num_envs: usize) -> Result<Self, EnvError> {
        if num_envs == 0 {
            return Err(EnvError::NoEnvs);
        }
        Python::attach(|py| {
            let module = import_hrl_envs(py)?;
            let make = |seed: u64| -> PyResult<Py<PyAny>> {
                let kwargs = PyDict::new(py);
                kwargs.set_item("mode", &spec.mode)?;
                kwargs.set_item("seed", seed)?;
                kwargs.set_item("action_repeat", spec.action_repeat)?;
                for (k, v) in &spec.params {
                    kwargs.set_item(k, v)?;
                }
                if let Some(layout) = &spec.layout {
                    kwargs.set_item("layout", layout)?;
                }
                Ok(module
                    .getattr("make")?
                    .call((&spec.name,), Some(&kwargs))?
                    .unbind())
            };
            let mut envs = Vec::with_capacity(num_envs);
            for i in 0..num_envs {
                let env = make(spec.seed + i as u64)
                    .map_err(|e| EnvError::python(py, "hrl_envs.make", e))?;
                envs.push(env);
            }
            let attr = |name: &str| -> Result<usize, EnvError> {
                envs[0]
                    .bind(py)
                    .getattr(name)
                    .and_then(|v| v.extract::<usize>())
                    .map_err(|e| EnvError::python(py, "reading env attributes", e))
            };
            let action_size = attr("action_size")?;
            let proprio_size = attr("proprio_size")?;
            let episode_length = attr("episode_length")?;
            Ok(EnvVec {
                spec: spec.clone(),
                action_size,
                proprio_size,
                episode_length,
                needs_reset: vec![true; num_envs],
                reset_once: false,
                buffers: StepBuffers::new(num_envs, proprio_size),
                envs,
            })
        })
    }

    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }
    pub fn action_size(&self) -> usize {
        self.action_size
    }
    pub fn proprio_size(&self) -> usize {
        self.proprio_size
    }
    /// Agent steps per episode.
    pub fn episode_length(&self) -> usize {
        self.episode_length
    }
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    /// The latest step of every env.
    pub fn buffers(&self) -> &StepBuffers {
        &self.buffers
    }

    /// Resets every env.
    pub fn reset(&mut self) -> Result<&StepBuffers, EnvError> {
        self.needs_reset.iter_mut().for_each(|r| *r = true);
        self.reset_once = true;
        self.advance(None)
    }

    /// Steps every env with its row of `actions` (`[N, A]`, row-major); envs that finished
    /// their episode on the previous step are reset instead.
    pub fn step(&mut self, actions: &[f32]) -> Result<&StepBuffers, EnvError> {
        let (num_envs, action_size) = (self.num_envs(), self.action_size);
        if actions.len() != num_envs * action_size {
            return Err(EnvError::ActionShape {
                got: actions.len(),
                num_envs,
                action_size,
            });
        }
        if !self.reset_once {
            return Err(EnvError::NotReset);
        }
        self.advance(Some(actions))
    }

    fn advance(&mut self, actions: Option<&[f32]>) -> Result<&StepBuffers, EnvError> {
        let a = self.action_size;
        Python::attach(|py| {
            for i in 0..self.envs.len() {
                let env = self.envs[i].bind(py);
                let result = match actions {
                    Some(actions) if !self.needs_reset[i] => {
                        let action = PyArray1::from_slice(py, &actions[i * a..(i + 1) * a]);
                        env.call_method1("step", (action,))
                            .map_err(|e| EnvError::python(py, "env.step", e))?
                    }
                    _ => env
                        .call_method0("reset")
                        .map_err(|e| EnvError::python(py, "env.reset", e))?,
                };
                let obs = result
                    .cast::<PyDict>()
                    .map_err(|_| EnvError::BadObservation {
                        env: i,
                        key: "step result",
                        problem: "not a dict".into(),
                    })?;
                self.needs_reset[i] = write_row(py, obs, i, self.proprio_size, &mut self.buffers)?;
            }
            Ok(&self.buffers)
        })
    }
}

/// Copies one step dict into row `i`; returns whether the episode ended.
fn write_row(
    py: Python<'_>,
    obs: &Bound<'_, PyDict>,
    i: usize,
    proprio_size: usize,
    out: &mut StepBuffers,
) -> Result<bool, EnvError> {
    let item = |key: &'static str| -> Result<Bound<'_, PyAny>, EnvError> {
        obs.get_item(key)
            .map_err(|e| EnvError::python(py, "reading a step dict", e))?
            .ok_or(EnvError::BadObservation {
                env: i,
                key,
                problem: "missing".into(),
            })
    };
    let bad = |key: &'static str, problem: String| EnvError::BadObservation {
        env: i,
        key,
        problem,
    };

    let image = item("image")?;
    let image = image
        .cast::<numpy::PyArray3<u8>>()
        .map_err(|_| bad("image", "not a 3-D uint8 numpy array".into()))?;
    if image.shape() != IMAGE_SHAPE {
        return Err(bad(
            "image",
            format!("shape {:?}, expected {IMAGE_SHAPE:?}", image.shape()),
        ));
    }
    let image = image.readonly();
    let pixels = image
        .as_slice()
        .map_err(|_| bad("image", "not C-contiguous".into()))?;
    out.image[i * IMAGE_BYTES..(i + 1) * IMAGE_BYTES].copy_from_slice(pixels);

    if proprio_size > 0 {
        let proprio = item("proprio")?;
        let proprio = proprio
            .cast::<numpy::PyArray1<f32>>()
            .map_err(|_| bad("proprio", "not a 1-D float32 numpy array".into()))?
            .readonly();
        let values = proprio
            .as_slice()
            .map_err(|_| bad("proprio", "not C-contiguous".into()))?;
        if values.len() != proprio_size {
            return Err(bad(
                "proprio",
                format!("{} values, expected {proprio_size}", values.len()),
            ));
        }
        out.proprio[i * proprio_size..(i + 1) * proprio_size].copy_from_slice(values);
    }

    let flag = |key: &'static str| -> Result<u8, EnvError> {
        item(key)?
            .extract::<bool>()
            .map(u8::from)
            .map_err(|_| bad(key, "not a bool".into()))
    };
    out.reward[i] = item("reward")?
        .extract::<f32>()
        .map_err(|_| bad("reward", "not a float".into()))?;
    out.is_first[i] = flag("is_first")?;
    out.is_last[i] = flag("is_last")?;
    out.is_terminal[i] = flag("is_terminal")?;

    if out.is_first[i] == 1 {
        let task = item("task")?;
        out.task_params[i] = task
            .get_item("params")
            .and_then(|p| p.extract::<BTreeMap<String, f64>>())
            .map_err(|_| bad("task", "no float dict under 'params'".into()))?;
    }
    if out.is_last[i] == 1 {
        out.metrics[i] = item("metrics")?
            .extract::<BTreeMap<String, f64>>()
            .map_err(|_| bad("metrics", "not a str -> float dict".into()))?;
        out.top_down[i] = match obs
            .get_item("top_down")
            .map_err(|e| EnvError::python(py, "reading a step dict", e))?
        {
            None => None,
            Some(top) => {
                let field = |key: &'static str| {
                    top.get_item(key).map_err(|_| {
                        bad(
                            "top_down",
                            format!("no '{key}' (path, targets and walls are all required)"),
                        )
                    })
                };
                let points = |key: &'static str| -> Result<Vec<[f32; 2]>, EnvError> {
                    field(key)?
                        .extract()
                        .map_err(|_| bad("top_down", format!("'{key}' is not a list of [x, y]")))
                };
                Some(TopDown {
                    path: points("path")?,
                    targets: points("targets")?,
                    walls: field("walls")?.extract().map_err(|_| {
                        bad(
                            "top_down",
                            "'walls' is not a list of [cx, cy, half_x, half_y]".into(),
                        )
                    })?,
                })
            }
        };
    }
    Ok(out.is_last[i] == 1)
}
