//! tract on its own thread: the control loop hands it a batch and never waits past its
//! deadline, so a slow or hung policy delays nothing and its late answers are thrown away.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

use crate::policy::{Policy, PolicyError};

/// One batch to run.
struct Request {
    obs: Vec<f32>,
    mask: Vec<f32>,
    reply: oneshot::Sender<Reply>,
}

/// A finished batch.
#[derive(Debug)]
pub struct Reply {
    /// `[B][3]` actions, or why there are none.
    pub actions: Result<Vec<f32>, String>,
    /// Inference time.
    pub took: Duration,
    /// The buffers, handed back for reuse.
    pub obs: Vec<f32>,
    /// The mask buffer.
    pub mask: Vec<f32>,
}

/// The policy thread.
pub struct Worker {
    tx: Option<SyncSender<Request>>,
    thread: Option<std::thread::JoinHandle<()>>,
    stall_ms: Arc<AtomicU64>,
    /// Batch size.
    pub batch: usize,
    /// The model card's name.
    pub model: String,
}

impl std::fmt::Debug for Worker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Worker")
            .field("batch", &self.batch)
            .finish()
    }
}

impl Worker {
    /// Loads the model (card checked) for `batch` drones, its braking layer holding them
    /// within the altitudes `band` and drone i below `tops[i]` (see
    /// [`Policy::hold_within`], [`Policy::cruise_under`]), and starts the thread.
    pub fn start(
        dir: &std::path::Path,
        batch: usize,
        band: (f32, f32),
        tops: &[f32],
    ) -> Result<Self, PolicyError> {
        let mut policy = Policy::load(dir, batch)?;
        if policy.hold_within(band.0, band.1) {
            tracing::info!(
                lo = band.0,
                hi = band.1,
                "the policy's braking layer holds the shield's altitude band"
            );
        }
        let capped = tops.iter().any(|t| t.is_finite());
        if !policy.cruise_under(tops) && capped {
            tracing::warn!(
                "{}: the model brakes inside its graph, so daemon.cruise_headroom cannot hold \
                 it; it may cruise anywhere in the band",
                dir.display()
            );
        }
        let model = policy.card.name.clone();
        // One batch may wait in the channel's slot while the worker runs another; `submit`
        // refuses any beyond that.
        let (tx, rx) = sync_channel::<Request>(1);
        let stall_ms = Arc::new(AtomicU64::new(0));
        let stall = stall_ms.clone();
        let thread = std::thread::Builder::new()
            .name("policy".into())
            .spawn(move || {
                while let Ok(req) = rx.recv() {
                    let s = stall.load(Ordering::Relaxed);
                    if s > 0 {
                        std::thread::sleep(Duration::from_millis(s));
                    }
                    let t0 = Instant::now();
                    let actions = policy
                        .run(&req.obs, &req.mask)
                        .map(|(a, _)| a)
                        .map_err(|e| e.to_string());
                    let _ = req.reply.send(Reply {
                        actions,
                        took: t0.elapsed(),
                        obs: req.obs,
                        mask: req.mask,
                    });
                }
            })
            .map_err(|e| PolicyError::Model {
                path: dir.into(),
                problem: format!("cannot start the policy thread: {e}"),
            })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            stall_ms,
            batch,
            model,
        })
    }

    /// Hands a batch over; `None` when the worker is still busy with an earlier one.
    pub fn submit(&self, obs: Vec<f32>, mask: Vec<f32>) -> Option<oneshot::Receiver<Reply>> {
        let (reply, rx) = oneshot::channel();
        let tx = self.tx.as_ref()?;
        match tx.try_send(Request { obs, mask, reply }) {
            Ok(()) => Some(rx),
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => None,
        }
    }

    /// Makes every later batch wait `ms` first: a stand-in for a policy that hangs, used by
    /// the tests to show that late outputs are never flown.
    pub fn set_stall_ms(&self, ms: u64) {
        self.stall_ms.store(ms, Ordering::Relaxed);
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.tx = None;
        self.stall_ms.store(0, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
