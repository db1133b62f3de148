//! A map's obstacles against the goals: none inside or too near one, nor, when drones land
//! at their goals, over one.

use super::*;

/// A config whose one goal is (10, 10) at 5 m up, over a map with a pillar of radius 1 m
/// and `height` at (10, `east`), resolved with `daemon` added to its daemon section; its
/// error as the user reads it.
fn with_pillar(east: f32, height: f32, daemon: &str) -> Result<Config, String> {
    let dir = std::env::temp_dir().join(format!("swarmpilot-goal-map-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let map = dir.join(format!("map-{east}-{height}.toml"));
    std::fs::write(
        &map,
        format!(
            "format = 1\nname = \"m\"\n[arena]\nsize_x = 50.0\nsize_y = 50.0\nfloor = 2.0\n\
             ceiling = 20.0\n[[obstacles]]\nshape = \"cylinder\"\nx = 10.0\ny = {east:?}\n\
             radius = 1.0\nheight = {height:?}\n"
        ),
    )
    .unwrap();
    let text = format!(
        "[daemon]\npolicy = {:?}\nmap = {map:?}\n{daemon}\n[[vehicle]]\n\
         endpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [10.0, 10.0, -5.0] }}\n",
        policy_dir()
    );
    let r = Config::resolve(
        FileConfig::parse(&text, Path::new("s.toml")).unwrap(),
        Path::new("s.toml"),
    )
    .map_err(|e| e.with_lines(&text, &[]).to_string());
    let _ = std::fs::remove_file(&map);
    r
}

#[test]
fn a_goal_inside_or_too_near_a_map_obstacle_is_refused_at_its_line() {
    // Inside it, and 0.5 m off it: nearer than the 0.3 m radius and 0.6 m margin.
    for (east, says) in [(10.0, "lies inside"), (11.5, "lies 0.50 m from")] {
        let e = with_pillar(east, 10.0, "").unwrap_err();
        assert!(
            e.contains("line 8, `vehicle[0].goal`")
                && e.contains(says)
                && e.contains("obstacles[0]"),
            "{east}: {e}"
        );
    }
    // 1 m off it is fine.
    assert!(with_pillar(12.0, 10.0, "").is_ok());
}

#[test]
fn a_goal_over_an_obstacle_is_refused_where_drones_land_at_their_goals() {
    // A 3 m pillar under the 5 m goal: the goal is clear, the landing below it is not.
    let e = with_pillar(10.0, 3.0, "").unwrap_err();
    assert!(
        e.contains("line 8, `vehicle[0].goal`")
            && e.contains("is over the map's obstacles[0]")
            && e.contains("on_arrival"),
        "{e}"
    );
    // Beside it by more than the standoff, or holding at the goal instead of landing.
    assert!(with_pillar(12.0, 3.0, "").is_ok());
    assert!(with_pillar(10.0, 3.0, "on_arrival = \"hold\"").is_ok());
}
