//! M swarm environments stepped as one batch into flat, preallocated `f32` buffers.
//!
//! Agent `a = env * N + drone` indexes every per-agent buffer. Environments are independent,
//! so they step in parallel (rayon) and the result does not depend on the thread count.
//! After construction, stepping allocates nothing.

use std::sync::Arc;

use rayon::prelude::*;

use crate::env::{EnvError, SceneSource, StepOut, SwarmEnv};
use crate::rng::splitmix64;
use crate::task::{DroneEpisode, RewardTerms, TaskConfig};

/// One environment zipped with its actions and its slices of every output buffer.
type EnvSlices<'a> = (
    (
        (
            (
                (
                    (
                        (
                            ((&'a mut SwarmEnv, &'a [f32]), &'a mut [f32]),
                            &'a mut [f32],
                        ),
                        &'a mut [f32],
                    ),
                    &'a mut [u8],
                ),
                &'a mut [u8],
            ),
            &'a mut [u8],
        ),
        &'a mut [f32],
    ),
    &'a mut u8,
);

/// The most agents (environments x drones) one batch holds: 512 times a training run's,
/// and a bound on the buffers sized by it (about 40 MB of observations).
pub const MAX_AGENTS: usize = 1 << 16;

/// Refuses a batch of `envs` environments of `drones` drones bigger than [`MAX_AGENTS`],
/// before anything is sized by it.
pub fn check_size(envs: usize, drones: usize) -> Result<(), EnvError> {
    if envs.saturating_mul(drones) > MAX_AGENTS {
        return Err(EnvError::TooManyAgents { envs, drones });
    }
    Ok(())
}

/// A batch of environments and the buffers they write.
pub struct VecEnv {
    envs: Vec<SwarmEnv>,
    drones: usize,
    step_len: usize,
    parallel: bool,
    /// Observation per agent (`[M * N][1 + n][D]`).
    pub obs: Vec<f32>,
    /// Total reward per agent (`[M * N]`).
    pub reward: Vec<f32>,
    /// Reward terms per agent (`[M * N][5]`).
    pub terms: Vec<f32>,
    /// Terminal this step (goal or crash) per agent.
    pub terminated: Vec<u8>,
    /// Cut off by the step limit this step, per agent.
    pub truncated: Vec<u8>,
    /// Flying during this step (reward counts), per agent.
    pub active: Vec<u8>,
    /// 1 for each environment whose episode ended this step (and which has reset).
    pub env_done: Vec<u8>,
    /// Last observation of a finished episode, valid for the agents of `env_done` envs.
    pub final_obs: Vec<f32>,
}

impl VecEnv {
    /// `sources.len()` environments of `drones` drones each, env `i` drawing from
    /// `sources[i]` and seeded from `seed` and `i`. To co-train on several scenes, repeat
    /// the sources in the mix you want. `parallel` steps environments on rayon's pool.
    pub fn new(
        task: TaskConfig,
        drones: usize,
        sources: Vec<SceneSource>,
        seed: u64,
        parallel: bool,
    ) -> Result<Self, EnvError> {
        check_size(sources.len(), drones)?;
        let task = Arc::new(task);
        let build = |(i, s): (usize, SceneSource)| {
            SwarmEnv::new(
                task.clone(),
                drones,
                s,
                splitmix64(seed ^ splitmix64(i as u64 + 1)),
                i as u32,
            )
        };
        let envs: Vec<SwarmEnv> = if parallel {
            sources
                .into_par_iter()
                .enumerate()
                .map(build)
                .collect::<Result<_, _>>()?
        } else {
            sources
                .into_iter()
                .enumerate()
                .map(build)
                .collect::<Result<_, _>>()?
        };
        let m = envs.len();
        let agents = m * drones;
        let step_len = task.step_obs_len();
        let mut v = Self {
            envs,
            drones,
            step_len,
            parallel,
            obs: vec![0.0; agents * step_len],
            reward: vec![0.0; agents],
            terms: vec![0.0; agents * RewardTerms::COUNT],
            terminated: vec![0; agents],
            truncated: vec![0; agents],
            active: vec![0; agents],
            env_done: vec![0; m],
            final_obs: vec![0.0; agents * step_len],
        };
        v.write_all_obs();
        Ok(v)
    }

    fn write_all_obs(&mut self) {
        let per = self.drones * self.step_len;
        for (e, o) in self.envs.iter_mut().zip(self.obs.chunks_exact_mut(per)) {
            e.write_obs(o);
        }
    }

    /// Resets every environment (new episodes, no records) and rewrites `obs`.
    pub fn reset(&mut self) -> Result<(), EnvError> {
        for e in &mut self.envs {
            e.reset()?;
        }
        self.write_all_obs();
        Ok(())
    }

    /// Steps every environment with `actions` (`[M * N][3]`).
    pub fn step(&mut self, actions: &[f32]) -> Result<(), EnvError> {
        let n = self.drones;
        assert_eq!(
            actions.len(),
            self.envs.len() * n * 3,
            "actions: expected [M * N][3]"
        );
        let per = n * self.step_len;
        let t = RewardTerms::COUNT;
        let work = |(((((((((e, a), o), r), tm), te), tr), ac), f), d): EnvSlices<'_>| {
            let out = StepOut {
                obs: o,
                reward: r,
                terms: tm,
                terminated: te,
                truncated: tr,
                active: ac,
                final_obs: f,
            };
            e.step(a, out).map(|ended| *d = u8::from(ended))
        };
        if self.parallel {
            self.envs
                .par_iter_mut()
                .zip(actions.par_chunks_exact(n * 3))
                .zip(self.obs.par_chunks_exact_mut(per))
                .zip(self.reward.par_chunks_exact_mut(n))
                .zip(self.terms.par_chunks_exact_mut(n * t))
                .zip(self.terminated.par_chunks_exact_mut(n))
                .zip(self.truncated.par_chunks_exact_mut(n))
                .zip(self.active.par_chunks_exact_mut(n))
                .zip(self.final_obs.par_chunks_exact_mut(per))
                .zip(self.env_done.par_iter_mut())
                .try_for_each(work)
        } else {
            self.envs
                .iter_mut()
                .zip(actions.chunks_exact(n * 3))
                .zip(self.obs.chunks_exact_mut(per))
                .zip(self.reward.chunks_exact_mut(n))
                .zip(self.terms.chunks_exact_mut(n * t))
                .zip(self.terminated.chunks_exact_mut(n))
                .zip(self.truncated.chunks_exact_mut(n))
                .zip(self.active.chunks_exact_mut(n))
                .zip(self.final_obs.chunks_exact_mut(per))
                .zip(self.env_done.iter_mut())
                .try_for_each(work)
        }
    }

    /// Moves the records of finished drone episodes into `into` (in environment order).
    pub fn drain_episodes(&mut self, into: &mut Vec<DroneEpisode>) {
        for e in &mut self.envs {
            e.drain_episodes(into);
        }
    }

    /// Number of environments M.
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Drones per environment N.
    pub fn drones(&self) -> usize {
        self.drones
    }

    /// Floats per agent per step (`(1 + n) * D`).
    pub fn step_obs_len(&self) -> usize {
        self.step_len
    }

    /// The environments (for inspection and visualisation).
    pub fn envs(&self) -> &[SwarmEnv] {
        &self.envs
    }
}
