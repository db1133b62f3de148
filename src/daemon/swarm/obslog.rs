//! `[daemon] obs_log`: each tick's observations as the policy read them, one JSON line per
//! tick, so flight can be compared with training token by token (tests/daemon/parity.rs).

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use super::Swarm;
use crate::daemon::vehicle::Intent;

/// The open log; a write error is reported once and ends the log, not the flight.
pub(super) struct ObsLog(std::io::BufWriter<std::fs::File>);

impl ObsLog {
    pub(super) fn create(path: &Path) -> std::io::Result<Self> {
        Ok(Self(std::io::BufWriter::new(std::fs::File::create(path)?)))
    }
}

#[derive(Serialize)]
struct Line<'a> {
    tick: u64,
    vehicles: Vec<VehicleLine<'a>>,
}

#[derive(Serialize)]
struct VehicleLine<'a> {
    phase: &'a str,
    /// The autopilot clock of the position the tokens were built from.
    boot_ms: Option<u32>,
    /// The policy's action this tick (after the action map, before the shield).
    action: Option<[f32; 3]>,
    obs: &'a [f32],
}

impl Swarm {
    /// Appends this tick's line: `intents` and `acted` (the policy answered) say which
    /// vehicles the policy gave an action.
    pub(super) fn log_obs(&mut self, intents: &[Intent], acted: bool) {
        let Some(log) = &mut self.obs_log else {
            return;
        };
        let sl = self.task.step_obs_len();
        let vehicles = self
            .members
            .iter()
            .enumerate()
            .map(|(i, m)| VehicleLine {
                phase: m.vehicle.phase.name(),
                boot_ms: m.vehicle.tel.global.map(|s| s.boot_ms),
                action: (acted && intents[i] == Intent::Policy)
                    .then_some(m.track.ledger.last_action),
                obs: &self.tokens.obs[i * sl..(i + 1) * sl],
            })
            .collect();
        let line = Line {
            tick: self.stats.ticks,
            vehicles,
        };
        let written = serde_json::to_writer(&mut log.0, &line)
            .map_err(std::io::Error::from)
            .and_then(|()| log.0.write_all(b"\n"));
        if let Err(e) = written {
            tracing::error!("obs_log: {e}; no more observations are logged");
            self.obs_log = None;
        }
    }

    /// Writes out what the log holds (at the end of the run).
    pub(super) fn flush_obs_log(&mut self) {
        if let Some(log) = &mut self.obs_log
            && let Err(e) = log.0.flush()
        {
            tracing::error!("obs_log: {e}");
        }
    }
}
