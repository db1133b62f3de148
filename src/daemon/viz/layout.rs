//! The layout every recording and stream is opened with: the swarm in 3D, a plot per
//! quantity with every drone in it, the shield's interventions by kind, and the events.

use rerun::blueprint::components::{LoopMode, PanelState, PlayState};
use rerun::blueprint::{
    Blueprint, BlueprintActivation, BlueprintPanel, Grid, Horizontal, SelectionPanel,
    Spatial3DView, TextLogView, TimePanel, TimeSeriesView, Vertical,
};

/// The plots: entity folder under `plots/`, title.
pub(super) const PLOTS: [(&str, &str); 7] = [
    ("goal_distance", "distance to goal (m)"),
    ("speed", "speed (m/s)"),
    ("speed_commanded", "commanded speed (m/s)"),
    ("altitude", "altitude (m)"),
    ("separation", "nearest drone (m)"),
    ("clearance", "nearest obstacle (m)"),
    ("interventions", "shield interventions, by kind"),
];

/// Sends the layout; a saved file plays from its start, a live stream follows the data.
pub(super) fn send(rec: &rerun::RecordingStream, saved: bool) -> rerun::RecordingStreamResult<()> {
    let plots = PLOTS.iter().map(|(folder, title)| {
        TimeSeriesView::new(*title)
            .with_origin(format!("/plots/{folder}"))
            .into()
    });
    let right = Vertical::new([
        Grid::new(plots).with_grid_columns(2).into(),
        TextLogView::new("events").with_origin("/events").into(),
    ])
    .with_row_shares([3.0, 1.0]);
    let root = Horizontal::new([
        Spatial3DView::new("swarm").with_origin("/world").into(),
        right.into(),
    ])
    .with_column_shares([3.0, 2.0]);
    let time = if saved {
        // Playing, not following, starts the viewer's clock at the file's first moment; the
        // loop also brings it there when the data reached the viewer before this layout did.
        TimePanel::new()
            .with_timeline("time")
            .with_play_state(PlayState::Playing)
            .with_loop_mode(LoopMode::All)
    } else {
        TimePanel::new()
            .with_timeline("time")
            .with_play_state(PlayState::Following)
    };
    // The side panels start folded away: the swarm and its plots get the window.
    Blueprint::new(root)
        .with_auto_views(false)
        .with_blueprint_panel(BlueprintPanel::from_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
        .with_time_panel(time.with_state(PanelState::Collapsed))
        .send(rec, BlueprintActivation::default())
}
