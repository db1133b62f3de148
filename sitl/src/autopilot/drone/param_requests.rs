//! The parameter protocol's requests answered from the autopilot's configuration: the
//! whole list, one read by name or index, and a set (answered with the value in force).

use mavlink::dialects::common::{MavSeverity, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA};
use mavlink::types::CharArray;

use super::super::params;
use super::{Drone, Outbox};

impl Drone {
    /// PARAM_REQUEST_LIST: every parameter, in index order.
    pub(super) fn param_list(&self, out: &mut Outbox) {
        for i in 0..params::count(self.flavour) {
            out.reply
                .extend(params::value(self.flavour, &self.cfg, self.sysid, i));
        }
    }

    /// PARAM_REQUEST_READ: one parameter, by its index, or by name when that is negative.
    pub(super) fn param_read(&self, r: &PARAM_REQUEST_READ_DATA, out: &mut Outbox) {
        let name = param_name(&r.param_id);
        let i = if r.param_index >= 0 {
            Some(r.param_index as usize)
        } else {
            params::index_of(self.flavour, &name)
        };
        out.reply
            .extend(i.and_then(|i| params::value(self.flavour, &self.cfg, self.sysid, i)));
    }

    /// PARAM_SET: the parameter set where we honour it, its value told to every link.
    pub(super) fn param_set(&mut self, r: &PARAM_SET_DATA, out: &mut Outbox) {
        let name = param_name(&r.param_id);
        if !params::type_fits(self.flavour, &name, r.param_type) {
            let text = format!("[pm] param types mismatch param: {name}");
            self.text(out, MavSeverity::MAV_SEVERITY_INFO, &text);
            return;
        }
        // The reply carries the value now in force, accepted or not.
        if let Some(i) = params::set(
            self.flavour,
            &mut self.cfg,
            &name,
            r.param_value,
            r.param_type,
        ) {
            out.broadcast
                .extend(params::value(self.flavour, &self.cfg, self.sysid, i));
        }
    }
}

/// A request's 16-byte parameter id as text, without its NUL padding.
fn param_name(id: &CharArray<16>) -> String {
    id.to_str().unwrap_or("").trim_end_matches('\0').to_string()
}
