//! What flies the drones in an evaluation (a model folder or a built-in reference) and the
//! per-worker instance that turns each step's observations into actions.

use std::path::{Path, PathBuf};

use rand::Rng;
use swarmpilot_sitl::baseline::PotentialField;
use swarmpilot_sitl::rng::{self, SimRng};
use swarmpilot_sitl::task::{History, TaskConfig};

use super::EvalError;
use crate::policy::{ModelCard, Policy};

/// A policy to evaluate.
#[derive(Clone, Debug, PartialEq)]
pub enum Controller {
    /// An exported model folder (`model.toml` + `model.onnx`), run with tract.
    Model(PathBuf),
    /// The classical potential-field reference (`swarmpilot_sitl::baseline`), with its gains.
    PotentialField(PotentialField),
    /// Zero action: every drone hovers where it is.
    Zero,
    /// Uniform random actions in [-1, 1]^3, seeded per drone and episode.
    Random,
}

impl Controller {
    /// The built-in references' names, as `--model` takes them.
    pub const BUILT_IN: [&'static str; 3] = ["potential-field", "zero", "random"];

    /// Reads `--model`: a built-in name, or else a model folder (which must hold a card).
    pub fn parse(s: &str) -> Result<Self, EvalError> {
        match s {
            "potential-field" | "potential_field" | "pf" => {
                Ok(Self::PotentialField(PotentialField::default()))
            }
            "zero" => Ok(Self::Zero),
            "random" => Ok(Self::Random),
            _ => {
                let dir = PathBuf::from(s);
                if dir.join("model.toml").is_file() {
                    Ok(Self::Model(dir))
                } else {
                    Err(EvalError::Settings(format!(
                        "`{s}` is neither a model folder (no {}) nor a built-in policy ({})",
                        dir.join("model.toml").display(),
                        Self::BUILT_IN.join(", ")
                    )))
                }
            }
        }
    }

    /// The name results are filed under: the model folder's name, or the built-in's.
    pub fn label(&self) -> String {
        match self {
            Self::Model(dir) => model_label(dir),
            Self::PotentialField(_) => "potential-field".into(),
            Self::Zero => "zero".into(),
            Self::Random => "random".into(),
        }
    }
}

fn model_label(dir: &Path) -> String {
    // `models/dtppo/` and `models/dtppo/.` both name `dtppo`.
    dir.components()
        .rev()
        .find_map(|c| match c {
            std::path::Component::Normal(n) => Some(n.to_string_lossy().into_owned()),
            _ => None,
        })
        .unwrap_or_else(|| "model".into())
}

/// One worker's instance of a controller for a batch of rows, each row a drone of some
/// episode (the runner says which, [`Actor::begin`]).
pub enum Actor {
    /// A tract plan at batch = rows, with each row's observation history.
    Model(Box<ModelActor>),
    /// The potential field.
    PotentialField(PotentialField),
    /// Hover.
    Zero,
    /// Random actions, each row from its drone's stream of the episode.
    Random(Vec<SimRng>),
}

/// The state a model needs between steps: its plan and the drones' L-step windows.
pub struct ModelActor {
    policy: Policy,
    label: String,
    history: History,
    window: Vec<f32>,
    mask: Vec<f32>,
}

impl Actor {
    /// Builds the instance (loads and optimises the model for a batch of `rows`).
    pub fn new(c: &Controller, task: &TaskConfig, rows: usize) -> Result<Self, EvalError> {
        let rows = rows.max(1);
        Ok(match c {
            Controller::Model(dir) => {
                let policy = Policy::load(dir, rows)?;
                let (l, s) = (task.history, task.step_obs_len());
                Self::Model(Box::new(ModelActor {
                    policy,
                    label: c.label(),
                    history: History::new(l, rows, s),
                    window: vec![0.0; rows * l * s],
                    mask: vec![0.0; rows * l],
                }))
            }
            Controller::PotentialField(pf) => Self::PotentialField(*pf),
            Controller::Zero => Self::Zero,
            Controller::Random => Self::Random((0..rows).map(|_| rng::stream(0, 0)).collect()),
        })
    }

    /// The model card, for a model.
    pub fn card(&self) -> Option<&ModelCard> {
        match self {
            Self::Model(m) => Some(&m.policy.card),
            _ => None,
        }
    }

    /// Gives `row` to drone `drone` of the episode with `policy_seed`: forgets the row's
    /// history, seeds its random stream from the drone's. A row past the last is ignored.
    pub fn begin(&mut self, row: usize, drone: usize, policy_seed: u64) {
        match self {
            Self::Model(m) => {
                if row < m.policy.batch() {
                    m.history.reset_agent(row);
                }
            }
            Self::Random(r) => {
                if let Some(r) = r.get_mut(row) {
                    *r = rng::stream(policy_seed, 0x7261_6e64 + drone as u64);
                }
            }
            Self::PotentialField(_) | Self::Zero => {}
        }
    }

    /// Writes the actions (`[N][3]`, in [-1, 1]) for this step's observations (`[N][1 + n][D]`),
    /// the same numbers a daemon's control tick would compute.
    pub fn act(
        &mut self,
        task: &TaskConfig,
        obs: &[f32],
        actions: &mut [f32],
    ) -> Result<(), EvalError> {
        let step = task.step_obs_len();
        match self {
            Self::Model(m) => {
                let (l, batch) = (task.history, m.policy.batch());
                m.history.push(obs);
                for a in 0..batch {
                    m.history.window(
                        a,
                        &mut m.window[a * l * step..(a + 1) * l * step],
                        &mut m.mask[a * l..(a + 1) * l],
                    );
                }
                // The exported graph's `action` is the policy's deterministic action.
                let (out, _value) = m.policy.run(&m.window, &m.mask)?;
                if out.len() != actions.len() {
                    return Err(EvalError::ActionShape {
                        model: m.label.clone(),
                        expected: actions.len(),
                        got: out.len(),
                    });
                }
                actions.copy_from_slice(&out);
            }
            Self::PotentialField(pf) => {
                for (a, act) in actions.chunks_exact_mut(3).enumerate() {
                    act.copy_from_slice(&pf.act(
                        task,
                        &task.sensor,
                        &obs[a * step..(a + 1) * step],
                    ));
                }
            }
            Self::Zero => actions.fill(0.0),
            Self::Random(streams) => {
                for (r, act) in streams.iter_mut().zip(actions.chunks_exact_mut(3)) {
                    act.iter_mut().for_each(|x| *x = r.random_range(-1.0..=1.0));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_ins_parse_and_folders_need_a_card() {
        assert_eq!(
            Controller::parse("potential-field").ok(),
            Some(Controller::PotentialField(PotentialField::default()))
        );
        assert_eq!(Controller::parse("zero").ok(), Some(Controller::Zero));
        assert_eq!(Controller::parse("random").ok(), Some(Controller::Random));
        let e = Controller::parse("/no/such/model").unwrap_err().to_string();
        assert!(
            e.contains("neither a model folder") && e.contains("potential-field"),
            "{e}"
        );
        assert_eq!(model_label(Path::new("models/dtppo/")), "dtppo");
        assert_eq!(Controller::Zero.label(), "zero");
    }

    #[test]
    fn random_actions_are_in_range_and_reproducible_per_drone_episode() {
        let task = TaskConfig::default();
        let obs = vec![0.0; 2 * task.step_obs_len()];
        let mut a = Actor::new(&Controller::Random, &task, 2).unwrap();
        let (mut x, mut y, mut z) = ([0.0f32; 6], [0.0f32; 6], [0.0f32; 6]);
        let begin = |a: &mut Actor, seed| (0..2).for_each(|d| a.begin(d, d, seed));
        begin(&mut a, 7);
        a.act(&task, &obs, &mut x).unwrap();
        begin(&mut a, 7);
        a.act(&task, &obs, &mut y).unwrap();
        begin(&mut a, 8);
        a.act(&task, &obs, &mut z).unwrap();
        assert_eq!(x, y);
        assert_ne!(x, z);
        assert_ne!(x[..3], x[3..], "each drone its own stream");
        assert!(x.iter().all(|v| (-1.0..=1.0).contains(v)));
        // A drone draws its stream whichever row it holds.
        let mut moved = Actor::new(&Controller::Random, &task, 4).unwrap();
        let mut w = [0.0f32; 12];
        moved.begin(3, 0, 7);
        moved.begin(1, 1, 7);
        moved
            .act(&task, &vec![0.0; 4 * task.step_obs_len()], &mut w)
            .unwrap();
        assert_eq!((&w[9..], &w[3..6]), (&x[..3], &x[3..]));
        moved.begin(4, 0, 9); // past the last row: ignored, not a panic
    }
}
