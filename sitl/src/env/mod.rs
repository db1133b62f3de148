//! One swarm episode at a time: N drones in one scene, stepped by the task contract.
//!
//! The environment, its episodes and observations are here; a policy step is in `step`,
//! its physics substeps in `physics`.

mod physics;
mod step;

use std::sync::Arc;

use crate::Vec3;
use crate::dynamics::Vehicle;
use crate::geometry::{Arena, World};
use crate::rng::{self, SimRng, splitmix64};
use crate::rules::Ledger;
use crate::scene::{GenerateError, Scene, SceneKind, SceneSpec, generate, place_drones};
use crate::task::{DroneEpisode, DroneView, Encoder, TaskConfig};

/// Where an environment's scenes come from.
#[derive(Clone, Debug)]
pub enum SceneSource {
    /// A fresh scene from the generator every `episodes_per_scene` episodes.
    Generated {
        /// Scene family.
        kind: SceneKind,
        /// Share of 5 m cells holding an obstacle.
        density: f32,
        /// The box the scenes fill.
        arena: Arena,
        /// Episodes flown in one scene before drawing the next (1 = a new scene each time).
        episodes_per_scene: u32,
    },
    /// Always this scene (from a file, say); its starts and goals place the drones.
    Fixed(Arc<Scene>),
    /// This map (a scene file without drones), with starts and goals drawn on it every
    /// episode as the generators place them ([`place_drones`]).
    Placed(Arc<Scene>),
}

impl SceneSource {
    /// A generated source on the default arena, a new scene every episode.
    pub fn generated(kind: SceneKind, density: f32) -> Self {
        SceneSource::Generated {
            kind,
            density,
            arena: Arena::default(),
            episodes_per_scene: 1,
        }
    }
}

/// The environment could not be built or reset.
#[derive(Debug, thiserror::Error)]
// Each variant's #[error] message says what its fields are.
#[allow(missing_docs)]
pub enum EnvError {
    /// The task configuration is unusable.
    #[error("task.{field}: {problem}")]
    Config {
        field: &'static str,
        problem: String,
    },
    /// A scene could not be generated.
    #[error(transparent)]
    Scene(#[from] GenerateError),
    /// A fixed scene places another number of drones.
    #[error("the scene `{scene}` places {placed} drones, the environment has {drones}")]
    DroneCount {
        /// Scene name.
        scene: String,
        /// Drones the scene places.
        placed: usize,
        /// Drones asked for.
        drones: usize,
    },
    /// No drones.
    #[error("an environment needs at least one drone")]
    NoDrones,
    /// More drones than an environment holds.
    #[error("an environment holds at most {MAX_DRONES} drones, got {0}")]
    TooManyDrones(usize),
    /// More agents than a batch of environments holds.
    #[error(
        "{envs} environments x {drones} drones: a batch holds at most {} agents",
        crate::vec_env::MAX_AGENTS
    )]
    TooManyAgents {
        /// Environments asked for.
        envs: usize,
        /// Drones in each.
        drones: usize,
    },
}

/// The most drones one environment holds: far above any swarm flown here. Its buffers are
/// sized by the count before a scene is drawn, so an absurd count is refused first.
pub const MAX_DRONES: usize = 4096;

/// Where a drone is in its episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// Flying to its goal under the policy.
    Flying,
    /// Reached its goal; hovers there.
    Arrived,
    /// Crashed (crash mode only); out of the episode.
    Crashed,
}

#[derive(Clone, Debug)]
struct Drone {
    vehicle: Vehicle,
    start: Vec3,
    goal: Vec3,
    status: Status,
    ledger: Ledger,
}

/// Output slices for one environment's step, each sized for its N drones.
pub struct StepOut<'a> {
    /// Observation of the step after this one (`[N][1 + n][D]`); after an episode end, the
    /// first observation of the new episode.
    pub obs: &'a mut [f32],
    /// Total reward (`[N]`).
    pub reward: &'a mut [f32],
    /// Reward terms (`[N][5]`, order of [`RewardTerms::NAMES`](crate::task::RewardTerms::NAMES)).
    pub terms: &'a mut [f32],
    /// 1 where the drone reached a terminal state this step (goal, crash).
    pub terminated: &'a mut [u8],
    /// 1 where the drone was cut off by the step limit this step.
    pub truncated: &'a mut [u8],
    /// 1 where the drone was flying during this step (its reward counts).
    pub active: &'a mut [u8],
    /// Last observation of the finished episode (`[N][1 + n][D]`), written only when the
    /// episode ended this step.
    pub final_obs: &'a mut [f32],
}

/// One swarm environment.
pub struct SwarmEnv {
    task: Arc<TaskConfig>,
    source: SceneSource,
    index: u32,
    seed: u64,
    episode: u64,
    step_in_episode: u32,
    scene: Arc<Scene>,
    world: Arc<World>,
    drones: Vec<Drone>,
    rng: SimRng,
    ranges: Vec<f32>,
    pairs: Vec<(u32, u32)>,
    touched_obstacle: Vec<bool>,
    touched_drone: Vec<bool>,
    encoder: Encoder,
    views: Vec<DroneView>,
    /// Per drone, at the start of a policy step: where it was and how far it may move
    /// before it could touch an obstacle (substeps skip the contact test until then).
    step_start: Vec<(Vec3, f32)>,
    finished: Vec<DroneEpisode>,
}

impl SwarmEnv {
    /// An environment of `drones` drones drawing scenes from `source`, seeded by `seed`.
    /// `index` identifies it in episode records. It starts reset.
    pub fn new(
        task: Arc<TaskConfig>,
        drones: usize,
        source: SceneSource,
        seed: u64,
        index: u32,
    ) -> Result<Self, EnvError> {
        task.validate()
            .map_err(|(field, problem)| EnvError::Config { field, problem })?;
        if drones == 0 {
            return Err(EnvError::NoDrones);
        }
        if drones > MAX_DRONES {
            return Err(EnvError::TooManyDrones(drones));
        }
        if let SceneSource::Fixed(s) = &source
            && s.drones() != drones
        {
            return Err(EnvError::DroneCount {
                scene: s.name.clone(),
                placed: s.drones(),
                drones,
            });
        }
        let k = task.sensor.rays();
        let placeholder = Arc::new(Scene {
            name: String::new(),
            kind: None,
            density: None,
            seed: None,
            arena: Arena::default(),
            origin: Default::default(),
            obstacles: vec![],
            starts: vec![],
            goals: vec![],
        });
        let mut env = Self {
            source,
            index,
            seed,
            episode: 0,
            step_in_episode: 0,
            world: Arc::new(placeholder.world()),
            scene: placeholder,
            drones: Vec::with_capacity(drones),
            rng: rng::stream(seed, 0x5157),
            ranges: vec![0.0; drones * k],
            // Only pairs within reach are kept: every pair for a small swarm (so a step
            // never allocates), 16 per drone for a big one, where all n^2 / 2 would be
            // 67 MB at MAX_DRONES; it grows past that only in a pile-up.
            pairs: Vec::with_capacity((drones * drones.saturating_sub(1) / 2).min(16 * drones)),
            touched_obstacle: vec![false; drones],
            touched_drone: vec![false; drones],
            encoder: Encoder::new(&task),
            views: vec![DroneView::default(); drones],
            step_start: vec![(Vec3::ZERO, 0.0); drones],
            finished: Vec::with_capacity(drones * 4),
            task,
        };
        env.load_episode(drones)?;
        Ok(env)
    }

    /// Seed of the scene for episode `episode` (generated sources).
    fn scene_seed(&self, episode: u64) -> u64 {
        let per = match self.source {
            SceneSource::Generated {
                episodes_per_scene, ..
            } => u64::from(episodes_per_scene.max(1)),
            SceneSource::Fixed(_) | SceneSource::Placed(_) => 1,
        };
        splitmix64(self.seed ^ splitmix64(episode / per + 1))
    }

    fn load_episode(&mut self, n: usize) -> Result<(), EnvError> {
        match &self.source {
            SceneSource::Generated {
                kind,
                density,
                arena,
                episodes_per_scene,
            } => {
                let fresh = self
                    .episode
                    .is_multiple_of(u64::from((*episodes_per_scene).max(1)))
                    || self.scene.starts.is_empty();
                if fresh {
                    let spec = SceneSpec {
                        arena: *arena,
                        ..SceneSpec::new(*kind, *density, n, self.scene_seed(self.episode))
                    };
                    let scene = Arc::new(generate(&spec)?);
                    self.world = Arc::new(scene.world());
                    self.scene = scene;
                }
            }
            SceneSource::Fixed(s) => {
                if !Arc::ptr_eq(s, &self.scene) {
                    self.scene = s.clone();
                    self.world = Arc::new(s.world());
                }
            }
            SceneSource::Placed(map) => {
                // The obstacles are the map's every episode: its world is built once.
                let first = self.scene.starts.is_empty();
                self.scene = Arc::new(place_drones(map, n, self.scene_seed(self.episode))?);
                if first {
                    self.world = Arc::new(map.world());
                }
            }
        }
        self.drones.clear();
        for i in 0..n {
            let params = self.task.dynamics.sample(&mut self.rng);
            let (start, goal) = (self.scene.starts[i], self.scene.goals[i]);
            self.drones.push(Drone {
                vehicle: Vehicle::new(params, start),
                start,
                goal,
                status: Status::Flying,
                ledger: Ledger::new(Some(start.distance(goal))),
            });
        }
        self.step_in_episode = 0;
        self.scan_all();
        Ok(())
    }

    /// Ends the current episode without records and starts the next one. A generated
    /// scene that cannot be made feasible is skipped for the next episode's seed (a few
    /// times) rather than leaving the environment stuck at its step limit.
    pub fn reset(&mut self) -> Result<(), EnvError> {
        let mut last = None;
        for _ in 0..8 {
            self.episode += 1;
            match self.load_episode(self.drones.len()) {
                Ok(()) => return Ok(()),
                Err(e @ EnvError::Scene(GenerateError::Infeasible { .. })) => last = Some(e),
                Err(e) => return Err(e),
            }
        }
        Err(last.unwrap_or(EnvError::NoDrones))
    }

    fn scan_all(&mut self) {
        let k = self.task.sensor.rays();
        for (i, d) in self.drones.iter().enumerate() {
            self.world.scan(
                &self.task.sensor,
                d.vehicle.pos,
                &mut self.ranges[i * k..(i + 1) * k],
            );
        }
    }

    /// Writes every drone's current observation (`[N][1 + n][D]`) into `out`.
    pub fn write_obs(&mut self, out: &mut [f32]) {
        let n = self.drones.len();
        assert_eq!(
            out.len(),
            n * self.task.step_obs_len(),
            "observation buffer size"
        );
        for (v, d) in self.views.iter_mut().zip(&self.drones) {
            *v = DroneView {
                pos: d.vehicle.pos,
                vel: d.vehicle.vel,
                goal: d.goal,
                last_action: d.ledger.last_action,
                last_reward: d.ledger.last_reward,
                arrived: d.status == Status::Arrived,
                visible: d.status != Status::Crashed,
            };
        }
        self.encoder.encode_all(&self.views, &self.ranges, out);
    }

    /// Takes the records of drones whose episodes ended since the last call.
    pub fn drain_episodes(&mut self, into: &mut Vec<DroneEpisode>) {
        into.append(&mut self.finished);
    }

    /// The current scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The current world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Number of drones.
    pub fn drones(&self) -> usize {
        self.drones.len()
    }

    /// Position of drone `i` (world NED).
    pub fn position(&self, i: usize) -> Vec3 {
        self.drones[i].vehicle.pos
    }

    /// Velocity of drone `i` (world NED).
    pub fn velocity(&self, i: usize) -> Vec3 {
        self.drones[i].vehicle.vel
    }

    /// Goal of drone `i` (world NED).
    pub fn goal(&self, i: usize) -> Vec3 {
        self.drones[i].goal
    }

    /// Status of drone `i`.
    pub fn status(&self, i: usize) -> Status {
        self.drones[i].status
    }

    /// Episodes started so far (0 for the first).
    pub fn episode(&self) -> u64 {
        self.episode
    }

    /// Policy steps into the current episode.
    pub fn step_in_episode(&self) -> u32 {
        self.step_in_episode
    }

    /// The task configuration.
    pub fn task(&self) -> &TaskConfig {
        &self.task
    }
}
