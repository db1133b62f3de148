//! The mission protocol of an autopilot that flies no missions: it lists none, clears
//! without complaint and takes no upload, each answer to its sender.

use mavlink::MavHeader;
use mavlink::dialects::common::{
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MavMessage, MavMissionResult, MavMissionType,
};

use super::super::flavour::Flavour;
use super::{Drone, Outbox};

/// MAV_COMP_ID_MISSIONPLANNER.
const MISSION_PLANNER: u8 = 190;

impl Drone {
    /// MISSION_REQUEST_LIST, MISSION_CLEAR_ALL and MISSION_COUNT addressed to us, answered;
    /// any other message is left alone.
    pub(super) fn mission_message(&mut self, from: MavHeader, msg: &MavMessage, out: &mut Outbox) {
        let reply = match msg {
            MavMessage::MISSION_REQUEST_LIST(r)
                if self.mission_for_me(r.target_system, r.target_component) =>
            {
                empty_list(from, r.mission_type)
            }
            MavMessage::MISSION_CLEAR_ALL(r)
                if self.mission_for_me(r.target_system, r.target_component) =>
            {
                mission_ack(from, r.mission_type, MavMissionResult::MAV_MISSION_ACCEPTED)
            }
            MavMessage::MISSION_COUNT(r)
                if self.mission_for_me(r.target_system, r.target_component) =>
            {
                mission_ack(from, r.mission_type, upload_result(r.count))
            }
            _ => return,
        };
        out.reply.push(reply);
    }

    /// Whether a mission message to `system`/`component` is ours, counting it if not: as
    /// any message, and on PX4 also for the mission planner's component
    /// (CHECK_SYSID_COMPID_MISSION).
    fn mission_for_me(&mut self, system: u8, component: u8) -> bool {
        if self.flavour == Flavour::Px4 && component == MISSION_PLANNER {
            return self.count_foreign(system == self.sysid);
        }
        self.for_me(system, component)
    }
}

/// What an upload of `count` items gets: a count of 0 clears, which PX4 acknowledges as
/// ACCEPTED; any item is one we cannot fly.
fn upload_result(count: u16) -> MavMissionResult {
    if count == 0 {
        MavMissionResult::MAV_MISSION_ACCEPTED
    } else {
        MavMissionResult::MAV_MISSION_UNSUPPORTED
    }
}

/// MISSION_COUNT of no items of `mission_type`, to `to`.
fn empty_list(to: MavHeader, mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 0,
        target_system: to.system_id as u8,
        target_component: to.component_id,
        mission_type,
        opaque_id: 0,
    })
}

/// MISSION_ACK of `result` for `mission_type`, to `to`.
fn mission_ack(
    to: MavHeader,
    mission_type: MavMissionType,
    result: MavMissionResult,
) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: to.system_id as u8,
        target_component: to.component_id,
        mavtype: result,
        mission_type,
        opaque_id: 0,
    })
}
