//! Commands with COMMAND_ACK handling: one in flight per vehicle, resent with
//! `confirmation` + 1 when unanswered, IN_PROGRESS waited for, refusals reported.

use mavlink::dialects::common::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, MavCmd, MavMessage, MavResult,
};
use tokio::time::{Duration, Instant};

use crate::daemon::link::COMPID;

/// Wait this long for an ack before resending (MAVSDK's value).
pub const RETRY_AFTER: Duration = Duration::from_millis(500);
/// Sends in all before giving up.
pub const TRIES: u8 = 3;
/// After IN_PROGRESS, wait this long for the final ack.
pub const IN_PROGRESS_WAIT: Duration = Duration::from_secs(5);
/// IN_PROGRESS acks extend the wait no further than this after the first: an autopilot
/// that answers nothing else cannot hold a vehicle in one phase for ever.
pub const MAX_IN_PROGRESS: Duration = Duration::from_secs(30);

/// How a command ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Outcome {
    /// ACCEPTED.
    Accepted(MavCmd),
    /// Any other final result (TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED, CANCELLED).
    Refused(MavCmd, MavResult),
    /// No final answer after every try.
    NoAnswer(MavCmd),
}

impl Outcome {
    /// The command it answers.
    pub fn command(&self) -> MavCmd {
        match *self {
            Self::Accepted(c) | Self::Refused(c, _) | Self::NoAnswer(c) => c,
        }
    }
}

#[derive(Clone, Debug)]
struct Pending {
    msg: COMMAND_LONG_DATA,
    deadline: Instant,
    tries: u8,
    /// The first IN_PROGRESS ack's time plus [`MAX_IN_PROGRESS`].
    in_progress_until: Option<Instant>,
    /// A refusal is an answer, not a problem: not counted.
    optional: bool,
}

/// Counters of the command traffic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CommandStats {
    /// Commands issued (not counting resends).
    pub issued: u32,
    /// Resends after a missing ack.
    pub resent: u32,
    /// Commands refused.
    pub refused: u32,
    /// Commands never answered.
    pub unanswered: u32,
}

/// The command channel of one vehicle.
#[derive(Clone, Debug)]
pub struct Commander {
    target: u8,
    /// Our sysid: acks addressed to another system (a GCS commanding the same vehicle)
    /// are not ours.
    us: u8,
    pending: Option<Pending>,
    done: Option<Outcome>,
    /// Counters.
    pub stats: CommandStats,
}

impl Commander {
    /// Commands from system `us` (component [`COMPID`]) for system `target` (component 1,
    /// the autopilot).
    pub fn new(target: u8, us: u8) -> Self {
        Self {
            target,
            us,
            pending: None,
            done: None,
            stats: CommandStats::default(),
        }
    }

    /// Whether a command is waiting for its ack.
    pub fn busy(&self) -> bool {
        self.pending.is_some()
    }

    /// The command in flight, if any.
    pub fn in_flight(&self) -> Option<MavCmd> {
        self.pending.as_ref().map(|p| p.msg.command)
    }

    /// Sends `cmd` with `params`, replacing any command still in flight.
    pub fn send(&mut self, cmd: MavCmd, params: [f32; 7], now: Instant, out: &mut Vec<MavMessage>) {
        self.issue(cmd, params, now, out, false);
    }

    /// As [`Commander::send`], for a request a vehicle may refuse without anything being
    /// wrong (a stream of a sensor it lacks): its refusal is reported but not counted.
    pub fn send_optional(
        &mut self,
        cmd: MavCmd,
        params: [f32; 7],
        now: Instant,
        out: &mut Vec<MavMessage>,
    ) {
        self.issue(cmd, params, now, out, true);
    }

    fn issue(
        &mut self,
        cmd: MavCmd,
        params: [f32; 7],
        now: Instant,
        out: &mut Vec<MavMessage>,
        optional: bool,
    ) {
        let msg = COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command: cmd,
            target_system: self.target,
            target_component: 1,
            confirmation: 0,
        };
        out.push(MavMessage::COMMAND_LONG(msg.clone()));
        self.stats.issued += 1;
        self.done = None;
        self.pending = Some(Pending {
            msg,
            deadline: now + RETRY_AFTER,
            tries: 1,
            in_progress_until: None,
            optional,
        });
    }

    /// Takes an ack addressed to us. Acks for other commands, or addressed to another
    /// system or component, are ignored; 0 (a MAVLink 1 ack, or one from before the targets
    /// were added) is taken as ours.
    pub fn on_ack(&mut self, ack: &COMMAND_ACK_DATA, now: Instant) {
        let Some(p) = &mut self.pending else {
            return;
        };
        let ours = |target: u8, us: u8| target == 0 || target == us;
        if ack.command != p.msg.command
            || !ours(ack.target_system, self.us)
            || !ours(ack.target_component, COMPID)
        {
            return;
        }
        match ack.result {
            MavResult::MAV_RESULT_IN_PROGRESS => {
                let until = *p.in_progress_until.get_or_insert(now + MAX_IN_PROGRESS);
                p.deadline = (now + IN_PROGRESS_WAIT).min(until);
            }
            MavResult::MAV_RESULT_ACCEPTED => {
                self.done = Some(Outcome::Accepted(p.msg.command));
                self.pending = None;
            }
            r => {
                self.stats.refused += u32::from(!p.optional);
                self.done = Some(Outcome::Refused(p.msg.command, r));
                self.pending = None;
            }
        }
    }

    /// Resends or gives up on an unanswered command; returns a finished command's outcome
    /// (once).
    pub fn poll(&mut self, now: Instant, out: &mut Vec<MavMessage>) -> Option<Outcome> {
        if let Some(p) = &mut self.pending
            && now >= p.deadline
        {
            if p.tries < TRIES {
                p.tries += 1;
                p.msg.confirmation = p.msg.confirmation.wrapping_add(1);
                p.deadline = now + RETRY_AFTER;
                out.push(MavMessage::COMMAND_LONG(p.msg.clone()));
                self.stats.resent += 1;
            } else {
                self.stats.unanswered += 1;
                self.done = Some(Outcome::NoAnswer(p.msg.command));
                self.pending = None;
            }
        }
        self.done.take()
    }

    /// Forgets the command in flight (the link went away).
    pub fn cancel(&mut self) {
        self.pending = None;
        self.done = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ack(cmd: MavCmd, result: MavResult) -> COMMAND_ACK_DATA {
        COMMAND_ACK_DATA {
            command: cmd,
            result,
            ..Default::default()
        }
    }

    #[tokio::test(start_paused = true)]
    async fn resends_with_rising_confirmation_then_gives_up() {
        let mut c = Commander::new(3, 245);
        let mut out = Vec::new();
        let t0 = Instant::now();
        c.send(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            t0,
            &mut out,
        );
        assert_eq!(c.poll(t0 + Duration::from_millis(100), &mut out), None);
        tokio::time::advance(Duration::from_millis(500)).await;
        assert_eq!(c.poll(Instant::now(), &mut out), None);
        tokio::time::advance(Duration::from_millis(500)).await;
        assert_eq!(c.poll(Instant::now(), &mut out), None);
        tokio::time::advance(Duration::from_millis(500)).await;
        let r = c.poll(Instant::now(), &mut out);
        assert_eq!(
            r,
            Some(Outcome::NoAnswer(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM))
        );
        let confirmations: Vec<u8> = out
            .iter()
            .map(|m| match m {
                MavMessage::COMMAND_LONG(c) => {
                    assert_eq!((c.target_system, c.target_component), (3, 1));
                    c.confirmation
                }
                _ => panic!("not a command"),
            })
            .collect();
        assert_eq!(confirmations, [0, 1, 2]);
        assert_eq!(c.stats.resent, 2);
        assert_eq!(c.stats.unanswered, 1);
        assert!(!c.busy());
    }

    #[test]
    fn an_ack_addressed_to_another_system_or_component_is_not_ours() {
        let mut c = Commander::new(1, 245);
        let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        c.send(
            cmd,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            Instant::now(),
            &mut Vec::new(),
        );
        let to = |system, component| COMMAND_ACK_DATA {
            target_system: system,
            target_component: component,
            ..ack(cmd, MavResult::MAV_RESULT_ACCEPTED)
        };
        // A ground station's (PX4 addresses acks to the sender, on every link) and another
        // component's of our system.
        for other in [to(255, 190), to(245, 1)] {
            c.on_ack(&other, Instant::now());
            assert!(c.busy(), "took {other:?}");
        }
        c.on_ack(&to(245, COMPID), Instant::now());
        assert!(!c.busy(), "our own ack");
        // Unaddressed (MAVLink 1, or before the fields existed): ours.
        c.send(cmd, [0.0; 7], Instant::now(), &mut Vec::new());
        c.on_ack(&to(0, 0), Instant::now());
        assert!(!c.busy());
    }

    #[tokio::test(start_paused = true)]
    async fn in_progress_extends_the_wait_and_refusals_are_reported() {
        let mut c = Commander::new(1, 245);
        let mut out = Vec::new();
        let cmd = MavCmd::MAV_CMD_NAV_TAKEOFF;
        c.send(cmd, [0.0; 7], Instant::now(), &mut out);
        c.on_ack(
            &ack(MavCmd::MAV_CMD_NAV_LAND, MavResult::MAV_RESULT_ACCEPTED),
            Instant::now(),
        );
        assert!(c.busy(), "an ack for another command is not ours");
        c.on_ack(&ack(cmd, MavResult::MAV_RESULT_IN_PROGRESS), Instant::now());
        tokio::time::advance(Duration::from_secs(4)).await;
        assert_eq!(c.poll(Instant::now(), &mut out), None);
        assert_eq!(out.len(), 1, "no resend while in progress");
        c.on_ack(&ack(cmd, MavResult::MAV_RESULT_ACCEPTED), Instant::now());
        assert_eq!(
            c.poll(Instant::now(), &mut out),
            Some(Outcome::Accepted(cmd))
        );
        c.send(cmd, [0.0; 7], Instant::now(), &mut out);
        c.on_ack(&ack(cmd, MavResult::MAV_RESULT_DENIED), Instant::now());
        assert_eq!(
            c.poll(Instant::now(), &mut out),
            Some(Outcome::Refused(cmd, MavResult::MAV_RESULT_DENIED))
        );
        assert_eq!(c.stats.refused, 1);
        c.send_optional(cmd, [0.0; 7], Instant::now(), &mut out);
        c.on_ack(&ack(cmd, MavResult::MAV_RESULT_DENIED), Instant::now());
        assert_eq!(
            c.poll(Instant::now(), &mut out),
            Some(Outcome::Refused(cmd, MavResult::MAV_RESULT_DENIED)),
            "an optional request's refusal is still reported"
        );
        assert_eq!(c.stats.refused, 1, "but not counted");
    }

    #[tokio::test(start_paused = true)]
    async fn in_progress_for_ever_ends_as_no_answer() {
        let mut c = Commander::new(1, 245);
        let mut out = Vec::new();
        let cmd = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        c.send(
            cmd,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            Instant::now(),
            &mut out,
        );
        // IN_PROGRESS every second, and nothing else.
        let mut outcome = None;
        for s in 0..120 {
            c.on_ack(&ack(cmd, MavResult::MAV_RESULT_IN_PROGRESS), Instant::now());
            tokio::time::advance(Duration::from_secs(1)).await;
            if let Some(o) = c.poll(Instant::now(), &mut out) {
                outcome = Some((o, s));
                break;
            }
        }
        let (o, s) = outcome.expect("still waiting after 2 minutes of IN_PROGRESS");
        assert_eq!(o, Outcome::NoAnswer(cmd));
        assert!((30..35).contains(&s), "gave up after {s} s");
    }
}
