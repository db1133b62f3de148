//! The vehicle's companion-loss failsafe, set by PARAM_SET at start and verified by the
//! PARAM_VALUE each answers with: PX4's offboard-loss action (COM_OBL_RC_ACT), ArduPilot's
//! GCS failsafe (FS_GCS_ENABLE) listening to our heartbeat (SYSID_MYGCS). What a vehicle
//! would otherwise do when the daemon dies: PX4 without RC degrades to a drifting descent
//! (its default Position action needs RC), ArduPilot hovers in GUIDED indefinitely.
//! Then the timeout after which the vehicle acts is read back (PX4 COM_OF_LOSS_T, ArduPilot
//! FS_GCS_TIMEOUT, with GUID_TIMEOUT, after which GUIDED stops) and reported; one longer
//! than `[failsafe] max_reaction_s` is refused.

use mavlink::dialects::common::{
    MavMessage, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA,
};
use swarmpilot_sitl::autopilot::Flavour;
use tokio::time::{Duration, Instant};

use crate::daemon::config::{CompanionLoss, FailsafePlan};

/// A PARAM_SET unanswered this long is sent again.
const RETRY_AFTER: Duration = Duration::from_millis(700);
/// Sends of one PARAM_SET before the vehicle is given up on.
const TRIES: u8 = 3;

/// The parameters read back after the set, the first being the timeout after which the
/// vehicle acts on a silent companion. On PX4 also what it does without RC, which a
/// companion-flown vehicle usually has none of: the RC-loss action (NAV_RCL_ACT) and where
/// it takes manual control from (COM_RC_IN_MODE), reported for the operator to check.
pub fn reads(flavour: Flavour) -> Vec<&'static str> {
    match flavour {
        Flavour::Px4 => vec!["COM_OF_LOSS_T", "NAV_RCL_ACT", "COM_RC_IN_MODE"],
        Flavour::ArduPilot => vec!["FS_GCS_TIMEOUT", "GUID_TIMEOUT"],
    }
}

/// The parameters (integer values) that make `flavour` do `plan.on_loss`, or why none do.
pub fn params(flavour: Flavour, plan: &FailsafePlan) -> Result<Vec<(&'static str, i32)>, String> {
    match (flavour, plan.on_loss) {
        // 5 Hold (AUTO.LOITER), 4 Land, 3 Return: the ones that run without RC.
        (Flavour::Px4, CompanionLoss::Hold) => Ok(vec![("COM_OBL_RC_ACT", 5)]),
        (Flavour::Px4, CompanionLoss::Land) => Ok(vec![("COM_OBL_RC_ACT", 4)]),
        (Flavour::Px4, CompanionLoss::Rtl) => Ok(vec![("COM_OBL_RC_ACT", 3)]),
        (Flavour::ArduPilot, CompanionLoss::Land) => {
            Ok(vec![("SYSID_MYGCS", plan.our_sysid.into()), ("FS_GCS_ENABLE", 5)])
        }
        (Flavour::ArduPilot, CompanionLoss::Rtl) => {
            Ok(vec![("SYSID_MYGCS", plan.our_sysid.into()), ("FS_GCS_ENABLE", 1)])
        }
        (Flavour::ArduPilot, CompanionLoss::Hold) => Err(
            "ArduPilot has no hold on companion loss: with FS_GCS_ENABLE = 0 it stops and hovers in GUIDED indefinitely (failsafe.on_companion_loss = \"land\" or \"rtl\", or failsafe.accept_unsafe_failsafe = true)".into(),
        ),
    }
}

/// Sets a list of parameters one by one, each verified by the value the vehicle answers.
#[derive(Clone, Debug)]
pub struct Setter {
    target: u8,
    flavour: Flavour,
    todo: Vec<(&'static str, i32)>,
    next: usize,
    sent: Option<(Instant, u8)>,
    outcome: Option<Result<(), String>>,
    /// `NAME = value` of every parameter set and verified.
    pub verified: Vec<String>,
    /// The parameters to read back, and what each read gave (`None`: no answer).
    reads: Vec<&'static str>,
    /// `NAME = value` of every parameter read back, or `NAME: no answer`.
    pub read: Vec<String>,
    /// After how long the vehicle acts on a silent companion (s), where it said.
    pub reaction_s: Option<f32>,
    max_reaction_s: f32,
}

impl Setter {
    /// Will set `todo` on system `target` (component 1), then read `reads` back, refusing a
    /// first one (the reaction timeout) above `max_reaction_s`.
    pub fn new(
        target: u8,
        flavour: Flavour,
        todo: Vec<(&'static str, i32)>,
        reads: Vec<&'static str>,
        max_reaction_s: f32,
    ) -> Self {
        Self {
            target,
            flavour,
            todo,
            next: 0,
            sent: None,
            outcome: None,
            verified: Vec::new(),
            reads,
            read: Vec::new(),
            reaction_s: None,
            max_reaction_s,
        }
    }

    /// The parameter being set or read: its name, and the value to set (`None`: a read).
    fn current(&self) -> Option<(&'static str, Option<i32>)> {
        match self.todo.get(self.next) {
            Some(&(name, v)) => Some((name, Some(v))),
            None => self
                .reads
                .get(self.next - self.todo.len())
                .map(|&n| (n, None)),
        }
    }

    /// Moves on to the next parameter.
    fn advance(&mut self) {
        self.next += 1;
        self.sent = None;
    }

    /// Sends or resends what is due; the outcome once every parameter is verified (or one
    /// cannot be).
    pub fn poll(&mut self, now: Instant, out: &mut Vec<MavMessage>) -> Option<Result<(), String>> {
        loop {
            if self.outcome.is_some() {
                return self.outcome.clone();
            }
            let Some((name, value)) = self.current() else {
                self.outcome = Some(Ok(()));
                continue;
            };
            match (self.sent, value) {
                (Some((at, _)), _) if now.saturating_duration_since(at) < RETRY_AFTER => {}
                (Some((_, tries)), Some(_)) if tries >= TRIES => {
                    self.outcome = Some(Err(format!(
                        "{name}: no PARAM_VALUE after {TRIES} PARAM_SETs"
                    )));
                }
                // An autopilot that lacks a parameter does not answer: reported, not refused.
                (Some((_, tries)), None) if tries >= TRIES => {
                    self.read.push(format!("{name}: no answer"));
                    self.advance();
                    continue;
                }
                (sent, value) => {
                    out.push(match value {
                        Some(v) => self.set(name, v),
                        None => self.request(name),
                    });
                    self.sent = Some((now, sent.map_or(1, |(_, t)| t + 1)));
                }
            }
            return self.outcome.clone();
        }
    }

    /// Takes a PARAM_VALUE: the parameter being set, verified or refused; the one being
    /// read, recorded (the reaction timeout checked).
    pub fn on_value(&mut self, p: &PARAM_VALUE_DATA) {
        let Some((name, want)) = self.current() else {
            return;
        };
        if self.outcome.is_some()
            || p.param_id.to_str().unwrap_or("").trim_end_matches('\0') != name
        {
            return;
        }
        let Some(want) = want else {
            // An integer parameter is read as the integer it is (PX4 sends its bits).
            let int = (p.param_type == MavParamType::MAV_PARAM_TYPE_INT32)
                .then(|| self.decode(p))
                .flatten();
            self.on_read(name, int.map_or(p.param_value, |i| i as f32));
            return;
        };
        let got = self.decode(p);
        if got == Some(want) {
            self.verified.push(format!("{name} = {want}"));
            self.advance();
        } else {
            self.outcome = Some(Err(format!(
                "{name}: set to {want}, the vehicle answers {}",
                got.map_or(format!("{}", p.param_value), |g| g.to_string())
            )));
        }
    }

    /// Records a read value; the first read is the reaction timeout.
    fn on_read(&mut self, name: &str, v: f32) {
        self.read.push(format!("{name} = {v}"));
        if self.next == self.todo.len() {
            self.reaction_s = Some(v);
            if !(v.is_finite() && v <= self.max_reaction_s) {
                self.outcome = Some(Err(format!(
                    "{name} = {v} s: the vehicle would wait that long after the daemon stops before it acts, more than failsafe.max_reaction_s = {} s",
                    self.max_reaction_s
                )));
                return;
            }
        }
        self.advance();
    }

    fn request(&self, name: &str) -> MavMessage {
        MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.target,
            target_component: 1,
            param_id: name.into(),
        })
    }

    fn set(&self, name: &str, value: i32) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: self.encode(value),
            target_system: self.target,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        })
    }

    /// PX4 carries integers bytewise in the float; ArduPilot casts them.
    fn encode(&self, v: i32) -> f32 {
        match self.flavour {
            Flavour::Px4 => f32::from_bits(v as u32),
            Flavour::ArduPilot => v as f32,
        }
    }

    fn decode(&self, p: &PARAM_VALUE_DATA) -> Option<i32> {
        match self.flavour {
            Flavour::Px4 if p.param_type == MavParamType::MAV_PARAM_TYPE_INT32 => {
                Some(p.param_value.to_bits() as i32)
            }
            _ if p.param_value.is_finite() && p.param_value.fract() == 0.0 => {
                Some(p.param_value as i32)
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(name: &str, v: f32, ty: MavParamType) -> PARAM_VALUE_DATA {
        PARAM_VALUE_DATA {
            param_value: v,
            param_id: name.into(),
            param_type: ty,
            ..Default::default()
        }
    }

    #[tokio::test(start_paused = true)]
    async fn each_parameter_is_set_verified_and_resent_until_answered() {
        let plan = FailsafePlan {
            on_loss: CompanionLoss::Land,
            accept_unsafe: false,
            our_sysid: 245,
            max_reaction_s: 10.0,
        };
        let mut s = Setter::new(
            2,
            Flavour::ArduPilot,
            params(Flavour::ArduPilot, &plan).unwrap(),
            Vec::new(),
            10.0,
        );
        let mut out = Vec::new();
        assert_eq!(s.poll(Instant::now(), &mut out), None);
        assert!(
            matches!(&out[0], MavMessage::PARAM_SET(p) if p.param_value == 245.0 && p.target_system == 2)
        );
        tokio::time::advance(RETRY_AFTER).await;
        assert_eq!(s.poll(Instant::now(), &mut out), None);
        assert_eq!(out.len(), 2, "resent when unanswered");
        let int = MavParamType::MAV_PARAM_TYPE_INT32;
        s.on_value(&value("SYSID_MYGCS", 245.0, int));
        assert_eq!(s.poll(Instant::now(), &mut out), None);
        assert!(matches!(&out[2], MavMessage::PARAM_SET(p) if p.param_value == 5.0));
        s.on_value(&value("FS_GCS_ENABLE", 5.0, int));
        assert_eq!(s.poll(Instant::now(), &mut out), Some(Ok(())));
        assert_eq!(s.verified, ["SYSID_MYGCS = 245", "FS_GCS_ENABLE = 5"]);
    }

    #[tokio::test(start_paused = true)]
    async fn a_value_that_does_not_stick_or_no_answer_names_the_parameter() {
        let plan = FailsafePlan {
            on_loss: CompanionLoss::Land,
            accept_unsafe: false,
            our_sysid: 245,
            max_reaction_s: 10.0,
        };
        let todo = params(Flavour::Px4, &plan).unwrap();
        let mut s = Setter::new(1, Flavour::Px4, todo.clone(), Vec::new(), 10.0);
        let mut out = Vec::new();
        s.poll(Instant::now(), &mut out);
        let MavMessage::PARAM_SET(p) = &out[0] else {
            panic!()
        };
        assert_eq!(p.param_value.to_bits(), 4, "PX4 integers go bytewise");
        s.on_value(&value(
            "COM_OBL_RC_ACT",
            f32::from_bits(0),
            MavParamType::MAV_PARAM_TYPE_INT32,
        ));
        let e = s.poll(Instant::now(), &mut out).unwrap().unwrap_err();
        assert!(
            e.contains("COM_OBL_RC_ACT") && e.contains("answers 0"),
            "{e}"
        );
        let mut silent = Setter::new(1, Flavour::Px4, todo, Vec::new(), 10.0);
        for _ in 0..4 {
            silent.poll(Instant::now(), &mut out);
            tokio::time::advance(RETRY_AFTER).await;
        }
        let e = silent.poll(Instant::now(), &mut out).unwrap().unwrap_err();
        assert!(e.contains("COM_OBL_RC_ACT: no PARAM_VALUE"), "{e}");
        let hold = FailsafePlan {
            on_loss: CompanionLoss::Hold,
            ..plan
        };
        assert!(
            params(Flavour::ArduPilot, &hold)
                .unwrap_err()
                .contains("FS_GCS_ENABLE")
        );
    }

    #[tokio::test(start_paused = true)]
    async fn the_reaction_timeout_is_read_back_and_a_long_one_refused() {
        let plan = FailsafePlan {
            on_loss: CompanionLoss::Land,
            accept_unsafe: false,
            our_sysid: 245,
            max_reaction_s: 10.0,
        };
        let (int, real) = (
            MavParamType::MAV_PARAM_TYPE_INT32,
            MavParamType::MAV_PARAM_TYPE_REAL32,
        );
        let setter = |fl| Setter::new(1, fl, params(fl, &plan).unwrap(), reads(fl), 10.0);
        let mut out = Vec::new();
        let mut ok = setter(Flavour::ArduPilot);
        ok.poll(Instant::now(), &mut out);
        ok.on_value(&value("SYSID_MYGCS", 245.0, int));
        ok.poll(Instant::now(), &mut out);
        ok.on_value(&value("FS_GCS_ENABLE", 5.0, int));
        assert_eq!(ok.poll(Instant::now(), &mut out), None, "reading");
        assert!(
            matches!(out.last(), Some(MavMessage::PARAM_REQUEST_READ(r)) if r.param_id.to_str().unwrap().starts_with("FS_GCS_TIMEOUT") && r.param_index == -1)
        );
        ok.on_value(&value("FS_GCS_TIMEOUT", 5.0, real));
        assert_eq!(ok.poll(Instant::now(), &mut out), None);
        // GUID_TIMEOUT unanswered (an older autopilot): reported, not refused.
        for _ in 0..TRIES {
            tokio::time::advance(RETRY_AFTER).await;
            ok.poll(Instant::now(), &mut out);
        }
        assert_eq!(ok.poll(Instant::now(), &mut out), Some(Ok(())));
        assert_eq!(ok.read, ["FS_GCS_TIMEOUT = 5", "GUID_TIMEOUT: no answer"]);

        // PX4's integer parameters come as their bits in the float: read as integers.
        let mut rc = setter(Flavour::Px4);
        rc.poll(Instant::now(), &mut out);
        rc.on_value(&value("COM_OBL_RC_ACT", f32::from_bits(4), int));
        rc.poll(Instant::now(), &mut out);
        rc.on_value(&value("COM_OF_LOSS_T", 1.0, real));
        rc.poll(Instant::now(), &mut out);
        rc.on_value(&value("NAV_RCL_ACT", f32::from_bits(2), int));
        rc.poll(Instant::now(), &mut out);
        rc.on_value(&value("COM_RC_IN_MODE", f32::from_bits(3), int));
        assert_eq!(rc.poll(Instant::now(), &mut out), Some(Ok(())));
        assert_eq!(
            rc.read,
            ["COM_OF_LOSS_T = 1", "NAV_RCL_ACT = 2", "COM_RC_IN_MODE = 3"]
        );
        assert_eq!(ok.reaction_s, Some(5.0));

        let mut slow = setter(Flavour::Px4);
        slow.poll(Instant::now(), &mut out);
        slow.on_value(&value("COM_OBL_RC_ACT", f32::from_bits(4), int));
        slow.poll(Instant::now(), &mut out);
        slow.on_value(&value("COM_OF_LOSS_T", 30.0, real));
        let e = slow.poll(Instant::now(), &mut out).unwrap().unwrap_err();
        assert!(
            e.contains("COM_OF_LOSS_T = 30") && e.contains("max_reaction_s"),
            "{e}"
        );
    }
}
