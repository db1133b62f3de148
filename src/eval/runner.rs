//! The parallel episode runner: every (cell, episode) is one job with its own seeds, flown by
//! whichever worker takes it, several at a time in lockstep (their flying drones rows of one
//! policy batch, which do not touch each other), so the results depend on the settings alone.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use indicatif::ProgressBar;
use swarmpilot_sitl::env::{SceneSource, StepOut, SwarmEnv};
use swarmpilot_sitl::task::{DroneEpisode, RewardTerms, TaskConfig};

use super::EvalError;
use super::controller::Actor;
use super::report::{EvalReport, Throughput};
use super::settings::EvalSettings;
use crate::policy::ModelCard;

/// One finished episode.
struct EpisodeRun {
    records: Vec<DroneEpisode>,
    agent_steps: u64,
}

/// What a worker hands back.
struct WorkerOutput {
    runs: Vec<(usize, EpisodeRun)>,
    card: Option<ModelCard>,
    policy_time: Duration,
    policy_rows: u64,
}

/// Flies every episode of every cell and summarises them. `progress` advances once per
/// finished episode (pass `ProgressBar::hidden()` for none).
pub fn run(s: &EvalSettings, progress: &ProgressBar) -> Result<EvalReport, EvalError> {
    if s.cells.is_empty() || s.episodes == 0 || s.drones == 0 || s.threads == 0 {
        return Err(EvalError::Settings(
            "an evaluation needs at least one cell, episode, drone and thread".into(),
        ));
    }
    s.task
        .validate()
        .map_err(|(field, problem)| EvalError::Settings(format!("task.{field}: {problem}")))?;
    let jobs: Vec<(usize, usize)> = (0..s.cells.len())
        .flat_map(|c| (0..s.episodes).map(move |e| (c, e)))
        .collect();
    // More workers than episodes would only load models nobody uses.
    let threads = s.threads.min(jobs.len());
    // Slots that no job would fill only widen every batch; a batch past a VecEnv's worth of
    // agents only costs memory.
    let most = (swarmpilot_sitl::vec_env::MAX_AGENTS / s.drones).max(1);
    let k = s
        .batch_episodes
        .clamp(1, jobs.len().div_ceil(threads).min(most));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("eval-{i}"))
        .build()
        .map_err(|e| EvalError::Threads {
            threads,
            problem: e.to_string(),
        })?;
    let task = Arc::new(s.task.clone());
    let next = AtomicUsize::new(0);
    let abort = AtomicBool::new(false);
    progress.set_length(jobs.len() as u64);
    let t0 = Instant::now();
    // One long-lived worker per pool thread, each with its own policy instance, taking
    // jobs from a shared counter until none are left.
    let outputs = pool.broadcast(|_| {
        let out = worker(s, k, &task, &jobs, &next, &abort, progress);
        if out.is_err() {
            abort.store(true, Ordering::Relaxed);
        }
        out
    });
    let seconds = t0.elapsed().as_secs_f64();
    let mut slots: Vec<Option<EpisodeRun>> = jobs.iter().map(|_| None).collect();
    let mut card = None;
    let mut policy_time = Duration::ZERO;
    let mut policy_rows = 0;
    for out in outputs {
        let out = out?;
        card = card.or(out.card);
        policy_time += out.policy_time;
        policy_rows += out.policy_rows;
        for (i, run) in out.runs {
            slots[i] = Some(run);
        }
    }
    let mut per_cell: Vec<Vec<Vec<DroneEpisode>>> = vec![Vec::new(); s.cells.len()];
    let mut cell_steps = vec![0u64; s.cells.len()];
    // Jobs are cell-major, episode-minor: each cell's episodes land in episode order.
    for (&(c, _), run) in jobs.iter().zip(slots) {
        let run = run.ok_or_else(|| EvalError::Settings("a job was left unflown".into()))?;
        cell_steps[c] += run.agent_steps;
        per_cell[c].push(run.records);
    }
    let agent_steps = cell_steps.iter().sum();
    Ok(EvalReport::new(
        s,
        card.as_ref(),
        &per_cell,
        &cell_steps,
        Throughput::new(
            seconds,
            jobs.len(),
            agent_steps,
            policy_time.as_secs_f64(),
            policy_rows,
            [threads, k],
        ),
    ))
}

/// Flies jobs from `next` until none are left, in a batch of `k` x drones rows: each flying
/// drone holds a row, a drone that stops flying gives its row back, and the next episode
/// starts as soon as it finds a row for each of its drones.
fn worker(
    s: &EvalSettings,
    k: usize,
    task: &Arc<TaskConfig>,
    jobs: &[(usize, usize)],
    next: &AtomicUsize,
    abort: &AtomicBool,
    progress: &ProgressBar,
) -> Result<WorkerOutput, EvalError> {
    let n = s.drones;
    let rows = k * n;
    let mut actor = Actor::new(&s.controller, task, rows)?;
    let step = task.step_obs_len();
    let (mut obs, mut actions) = (vec![0.0; rows * step], vec![0.0; rows * 3]);
    let mut free: Vec<usize> = (0..rows).collect();
    let mut flights: Vec<Flight> = Vec::new();
    let mut jobs_left = true;
    let mut out = WorkerOutput {
        runs: Vec::new(),
        card: actor.card().cloned(),
        policy_time: Duration::ZERO,
        policy_rows: 0,
    };
    loop {
        while jobs_left && free.len() >= n && !abort.load(Ordering::Relaxed) {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(&(c, e)) = jobs.get(i) else {
                jobs_left = false;
                break;
            };
            let mut flight = Flight::start(s, task, i, c, e)?;
            for (drone, r) in free.drain(free.len() - n..).enumerate() {
                actor.begin(r, drone, flight.policy_seed);
                flight.rows[drone] = Some(r);
            }
            flights.push(flight);
        }
        if flights.is_empty() {
            break;
        }
        // A free row keeps its last observation: the policy's rows are independent, so
        // what it computes there changes no flying drone's action.
        for f in &flights {
            for (drone, row) in f.rows.iter().enumerate() {
                if let Some(r) = *row {
                    obs[r * step..(r + 1) * step]
                        .copy_from_slice(&f.b.obs[drone * step..(drone + 1) * step]);
                }
            }
        }
        let t = Instant::now();
        actor.act(task, &obs, &mut actions)?;
        out.policy_time += t.elapsed();
        out.policy_rows += rows as u64;
        let mut j = 0;
        while j < flights.len() {
            let f = &mut flights[j];
            if f.step(&actions)? {
                free.extend(f.rows.iter().flatten());
                out.runs.push(flights.swap_remove(j).finish());
                progress.inc(1);
                continue;
            }
            f.release_stopped(&mut free);
            j += 1;
        }
    }
    Ok(out)
}

/// Episode `e` of cell `c` (job `job`) being flown on the simulator core.
//
// The same episodes flown end to end through the SITL and the daemon are in `mavlink.rs`;
// this core backend is the reference they are compared with.
struct Flight {
    job: usize,
    cell: usize,
    episode: usize,
    policy_seed: u64,
    env: SwarmEnv,
    b: Buffers,
    agent_steps: u64,
    /// The batch row each drone holds while it flies.
    rows: Vec<Option<usize>>,
    /// This step's actions, gathered from the batch (zero for a drone that holds no row).
    actions: Vec<f32>,
}

impl Flight {
    fn start(
        s: &EvalSettings,
        task: &Arc<TaskConfig>,
        job: usize,
        c: usize,
        e: usize,
    ) -> Result<Self, EvalError> {
        let cell = &s.cells[c];
        let seeds = cell.seeds(s.seed, e);
        let scene = cell.scene_for(&seeds, s.drones)?;
        // A fixed source: the environment's automatic reset after the episode reuses this
        // scene instead of generating one nobody flies.
        let mut env = SwarmEnv::new(
            task.clone(),
            s.drones,
            SceneSource::Fixed(scene),
            seeds.env,
            c as u32,
        )?;
        let mut b = Buffers::new(task, s.drones);
        env.write_obs(&mut b.obs);
        Ok(Self {
            job,
            cell: c,
            episode: e,
            policy_seed: seeds.policy,
            env,
            b,
            agent_steps: 0,
            rows: vec![None; s.drones],
            actions: vec![0.0; s.drones * 3],
        })
    }

    /// Flies one step of each drone's row of the batch `actions`; true when the episode
    /// has ended.
    fn step(&mut self, actions: &[f32]) -> Result<bool, EvalError> {
        for (a, row) in self.actions.chunks_exact_mut(3).zip(&self.rows) {
            match *row {
                Some(r) => a.copy_from_slice(&actions[r * 3..r * 3 + 3]),
                // Only flying drones act on their commands (the environment holds the rest).
                None => a.fill(0.0),
            }
        }
        let b = &mut self.b;
        let ended = self.env.step(
            &self.actions,
            StepOut {
                obs: &mut b.obs,
                reward: &mut b.reward,
                terms: &mut b.terms,
                terminated: &mut b.terminated,
                truncated: &mut b.truncated,
                active: &mut b.active,
                final_obs: &mut b.final_obs,
            },
        )?;
        self.agent_steps += b.active.iter().map(|&x| u64::from(x)).sum::<u64>();
        Ok(ended)
    }

    /// Gives `free` the rows of the drones that stopped flying this step (arrived or crashed).
    fn release_stopped(&mut self, free: &mut Vec<usize>) {
        let b = &self.b;
        let stopped = |i: usize| b.active[i] == 0 || b.terminated[i] != 0;
        for (i, row) in self.rows.iter_mut().enumerate() {
            if stopped(i) {
                free.extend(row.take());
            }
        }
    }

    /// The finished episode's records, named by its cell and episode, under its job.
    fn finish(mut self) -> (usize, EpisodeRun) {
        let mut records = Vec::with_capacity(self.b.active.len());
        self.env.drain_episodes(&mut records);
        for r in &mut records {
            // Records name their cell (`env`) and their episode within it.
            r.env = self.cell as u32;
            r.episode = self.episode as u64;
        }
        let run = EpisodeRun {
            records,
            agent_steps: self.agent_steps,
        };
        (self.job, run)
    }
}

/// One episode's step buffers.
struct Buffers {
    obs: Vec<f32>,
    reward: Vec<f32>,
    terms: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    active: Vec<u8>,
    final_obs: Vec<f32>,
}

impl Buffers {
    fn new(task: &TaskConfig, n: usize) -> Self {
        let s = task.step_obs_len();
        Self {
            obs: vec![0.0; n * s],
            reward: vec![0.0; n],
            terms: vec![0.0; n * RewardTerms::COUNT],
            terminated: vec![0; n],
            truncated: vec![0; n],
            active: vec![0; n],
            final_obs: vec![0.0; n * s],
        }
    }
}
