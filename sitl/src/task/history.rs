//! Observation history: per-step tokens kept in a ring, windows of L steps built on demand.

/// The last `len` steps of per-step observations for a batch of agents.
///
/// Each step is stored once; [`History::window`] assembles one agent's L-step window
/// (oldest first) only when a consumer needs it, so a rollout never holds L copies of a step.
/// Agents reset independently: steps from before an agent's reset are masked out.
#[derive(Clone, Debug)]
pub struct History {
    len: usize,
    agents: usize,
    step_len: usize,
    /// `[slot][agent][step_len]`.
    buf: Vec<f32>,
    /// Ring slot the next push writes.
    head: usize,
    /// Valid steps per agent, at most `len`.
    filled: Vec<usize>,
}

impl History {
    /// History of `len` steps for `agents` agents with `step_len` floats per step.
    pub fn new(len: usize, agents: usize, step_len: usize) -> Self {
        Self {
            len,
            agents,
            step_len,
            buf: vec![0.0; len * agents * step_len],
            head: 0,
            filled: vec![0; agents],
        }
    }

    /// Appends one step for every agent (`obs` is `[agents][step_len]`).
    pub fn push(&mut self, obs: &[f32]) {
        let n = self.agents * self.step_len;
        assert_eq!(obs.len(), n, "history push: expected {n} floats");
        self.buf[self.head * n..(self.head + 1) * n].copy_from_slice(obs);
        self.head = (self.head + 1) % self.len;
        for f in &mut self.filled {
            *f = (*f + 1).min(self.len);
        }
    }

    /// Forgets agent `a`'s past (call before pushing the first step of its new episode).
    pub fn reset_agent(&mut self, a: usize) {
        self.filled[a] = 0;
    }

    /// Valid steps of agent `a`.
    pub fn filled(&self, a: usize) -> usize {
        self.filled[a]
    }

    /// Writes agent `a`'s window, oldest step first, into `out` (`[len][step_len]`) and its
    /// step mask into `mask` (`[len]`, 1 = real step). Missing steps are zeros at the front.
    pub fn window(&self, a: usize, out: &mut [f32], mask: &mut [f32]) {
        let (l, s) = (self.len, self.step_len);
        let missing = l - self.filled[a];
        out[..missing * s].fill(0.0);
        mask[..missing].fill(0.0);
        for t in missing..l {
            // Window position t holds the step pushed (l - t) pushes ago.
            let slot = (self.head + t) % l;
            let src = (slot * self.agents + a) * s;
            out[t * s..(t + 1) * s].copy_from_slice(&self.buf[src..src + s]);
            mask[t] = 1.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_are_chronological_padded_and_reset_per_agent() {
        let mut h = History::new(3, 2, 1);
        let mut out = [0.0; 3];
        let mut mask = [0.0; 3];
        h.push(&[1.0, 10.0]);
        h.window(0, &mut out, &mut mask);
        assert_eq!((out, mask), ([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]));
        h.push(&[2.0, 20.0]);
        h.push(&[3.0, 30.0]);
        h.push(&[4.0, 40.0]);
        h.window(1, &mut out, &mut mask);
        assert_eq!((out, mask), ([20.0, 30.0, 40.0], [1.0; 3]));
        h.reset_agent(0);
        h.push(&[5.0, 50.0]);
        h.window(0, &mut out, &mut mask);
        assert_eq!((out, mask), ([0.0, 0.0, 5.0], [0.0, 0.0, 1.0]));
        h.window(1, &mut out, &mut mask);
        assert_eq!(out, [30.0, 40.0, 50.0]);
    }
}
