//! The drone in its world: collisions (crash or counted) and the obstacle sensor.

use super::*;

#[test]
fn collisions_crash_the_drone_or_are_only_counted() {
    use swarmpilot_sitl::geometry::Obstacle;
    for crash in [true, false] {
        let s = sitl(Flavour::Px4, 1, 2.0, None, |c| {
            c.autopilot.crash_on_collision = crash;
            let st = c.scene.starts[0];
            // A wall 4 m north of the drone.
            c.scene.obstacles = vec![Obstacle::Box {
                x: st.x + 4.0,
                y: st.y,
                half_x: 0.3,
                half_y: 10.0,
                yaw: 0.0,
                height: 30.0,
            }];
        });
        let g = Gcs::connect(&s.endpoints()[0], None);
        assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
        let amsl = home_amsl(&g, 1);
        g.command(
            1,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 3.0],
        );
        g.wait_altitude(1, 2.9, 10.0);
        let on = stream(g.conn.clone(), 1, [3.0, 0.0, 0.0]);
        assert_eq!(
            g.offboard_when_streaming(1, 10.0),
            Some(MavResult::MAV_RESULT_ACCEPTED)
        );
        let r = report_when(&s, 30.0, |r| r[0].counters.obstacle_collisions >= 1);
        // The crash's text went out before the report counted the contact: 2 s is for
        // the socket to deliver it, and with no crash, time for one to show if it would.
        let said = g.statustext(if crash { 10.0 } else { 2.0 }, "Crash detected");
        on.store(false, Ordering::Relaxed);
        let r = &r[0];
        assert!(r.counters.obstacle_collisions >= 1, "{:?}", r.counters);
        assert_eq!(said.is_some(), crash);
        assert_eq!(r.crashed(), crash);
        assert!(
            r.position[0] < s_start_x(&s) + 4.0,
            "never through the wall"
        );
    }
}

fn s_start_x(_s: &SitlHandle) -> f32 {
    // The scene is the same seeded empty scene every helper builds.
    generate(&SceneSpec::new(SceneKind::Empty, 0.0, 2, 3))
        .unwrap()
        .starts[0]
        .x
}

#[test]
fn obstacle_distance_sees_the_wall_in_the_right_bin() {
    use swarmpilot_sitl::geometry::Obstacle;
    let s = sitl(Flavour::Px4, 1, 2.0, None, |c| {
        let st = c.scene.starts[0];
        // A wall 6 m east of the drone (bin 18 of 72 at 5 degrees: 90 degrees, east).
        c.scene.obstacles = vec![Obstacle::Box {
            x: st.x,
            y: st.y + 6.0,
            half_x: 10.0,
            half_y: 0.25,
            yaw: 0.0,
            height: 30.0,
        }];
    });
    let g = Gcs::connect(&s.endpoints()[0], None);
    assert_eq!(g.arm(1, true), Some(MavResult::MAV_RESULT_ACCEPTED));
    let amsl = home_amsl(&g, 1);
    g.command(
        1,
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl + 3.0],
    );
    g.wait_altitude(1, 2.9, 10.0);
    g.drain();
    let od = g
        .wait(3.0, |_, m| match m {
            MavMessage::OBSTACLE_DISTANCE(o) => Some(o.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(od.increment, 5);
    let east = f32::from(od.distances[18]) / 100.0;
    assert!((east - 5.75).abs() < 0.1, "east bin {east} m");
    let west = od.distances[54];
    assert_eq!(west, od.max_distance + 1, "nothing to the west");
}
