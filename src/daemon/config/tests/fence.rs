//! The flight area: the geofence polygon, an explicit area, the floor and ceilings the
//! goals, take-off and cruise must keep.

use super::*;

#[test]
fn the_geofence_must_be_convex_and_a_closing_vertex_is_fine() {
    let square =
        "[safety.geofence]\npolygon = [[0.0, 0.0], [50.0, 0.0], [50.0, 50.0], [0.0, 50.0]]";
    assert!(safety_problems(square).is_empty());
    let closed = "[safety.geofence]\npolygon = [[0.0, 0.0], [50.0, 0.0], [50.0, 50.0], [0.0, 50.0], [0.0, 0.0]]";
    assert!(
        safety_problems(closed).is_empty(),
        "{:?}",
        safety_problems(closed)
    );
    let dart = "[safety.geofence]\npolygon = [[0.0, 0.0], [50.0, 0.0], [10.0, 10.0], [0.0, 50.0]]";
    let p = safety_problems(dart);
    assert!(
        p.iter()
            .any(|(k, m)| k == "safety.geofence.polygon" && m.contains("convex")),
        "{p:?}"
    );
}

#[test]
fn a_geofence_with_no_area_is_refused_at_its_line_not_blamed_on_the_goals() {
    // Collinear vertices turn neither way, so they passed as convex.
    for polygon in [
        "[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]",
        "[[0.0, 0.0], [20.0, 20.0], [10.0, 10.0], [0.0, 0.0]]",
        // A sliver: 0.5 m^2.
        "[[0.0, 0.0], [100.0, 0.0], [100.0, 0.01]]",
    ] {
        let text = format!(
            "[daemon]\npolicy = {:?}\n[safety.geofence]\npolygon = {polygon}\n[[vehicle]]\n\
             endpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [5.0, 0.0, -6.0] }}\n",
            policy_dir()
        );
        let e = Config::resolve(
            FileConfig::parse(&text, Path::new("s.toml")).unwrap(),
            Path::new("s.toml"),
        )
        .unwrap_err()
        .with_lines(&text, &[])
        .to_string();
        assert!(
            e.contains(
                "line 4, `safety.geofence.polygon`: has no area (its vertices are collinear)"
            ),
            "{polygon}: {e}"
        );
        assert!(!e.contains("vehicle[0].goal"), "{polygon}: {e}");
    }
    // A thin fence that still has room is a fence.
    assert!(
        safety_problems(
            "[safety.geofence]\npolygon = [[0.0, 0.0], [50.0, 0.0], [50.0, 15.0], [0.0, 15.0]]"
        )
        .is_empty()
    );
}

#[test]
fn a_landing_clearance_the_shield_would_not_let_a_drone_reach_is_refused() {
    let p = safety_problems("[safety]\nlanding_clearance = 1.0");
    assert!(
        p.iter()
            .any(|(k, m)| k == "safety.landing_clearance" && m.contains("1.40")),
        "{p:?}"
    );
    let p = safety_problems("[safety]\nlanding_search = 5000.0");
    assert!(p.iter().any(|(k, _)| k == "safety.landing_search"), "{p:?}");
    assert!(safety_problems("[safety]\nlanding_clearance = 2.0").is_empty());
}

/// The keys of the problems found in `safety_problems`' file.
#[test]
fn a_goal_outside_the_fence_or_its_band_is_refused() {
    let small = "[safety.geofence]\npolygon = [[0.0, 0.0], [8.0, 0.0], [8.0, 8.0], [0.0, 8.0]]";
    let p = safety_problems(small);
    assert!(
        p.iter()
            .any(|(k, m)| k == "vehicle[0].goal" && m.contains("polygon")),
        "{p:?}"
    );
    // On the boundary: inside the polygon, but not its margin inside.
    let edge = "[safety.geofence]\npolygon = [[0.0, 0.0], [10.5, 0.0], [10.5, 10.5], [0.0, 10.5]]";
    assert!(problem_keys(edge).contains(&"vehicle[0].goal".into()));
    // The goal flies at 5 m.
    let p = safety_problems("[safety.geofence]\nalt_min = 6.0");
    assert!(
        p.iter()
            .any(|(k, m)| k == "vehicle[0].goal" && m.contains("altitude")),
        "{p:?}"
    );
    assert!(problem_keys("[safety.geofence]\nalt_max = 5.5").contains(&"vehicle[0].goal".into()));
    assert!(safety_problems("[safety.geofence]\nalt_min = 3.0\nalt_max = 7.0").is_empty());
}

#[test]
fn an_explicit_area_bounds_a_mapless_flight_and_is_refused_beside_a_polygon() {
    // A goal 10 m out fits a 40 x 40 m area centred on the origin, not an 8 x 8 m one.
    assert!(problems_with("area = [40.0, 40.0]", "").is_empty());
    let p = problems_with("area = [8.0, 8.0]", "");
    assert!(p.iter().any(|(k, _)| k == "vehicle[0].goal"), "{p:?}");
    let p = problems_with("area = [0.0, 40.0]", "");
    assert_eq!(p[0].0, "daemon.area", "{p:?}");
    let fenced =
        "[safety.geofence]\npolygon = [[-20.0, -20.0], [20.0, -20.0], [20.0, 20.0], [-20.0, 20.0]]";
    let p = problems_with("area = [40.0, 40.0]", fenced);
    assert_eq!(p.len(), 1, "{p:?}");
    assert_eq!(p[0].0, "daemon.area", "{p:?}");
    // The resolved arena is the stated extent.
    let text = format!(
        "[daemon]\npolicy = {:?}\narea = [60.0, 30.0]\n[[vehicle]]\nendpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [10.0, 10.0, -5.0] }}\n",
        policy_dir()
    );
    let cfg = Config::resolve(
        FileConfig::parse(&text, Path::new("s.toml")).unwrap(),
        Path::new("s.toml"),
    )
    .unwrap();
    assert_eq!((cfg.map.arena.size_x, cfg.map.arena.size_y), (60.0, 30.0));
}

#[test]
fn the_cruise_ceiling_sits_its_headroom_above_the_take_off_or_the_goal() {
    let resolve = |daemon: &str| {
        let text = format!(
            "[daemon]\npolicy = {:?}\ntakeoff_alt = 5.0\n{daemon}\n\
             [[vehicle]]\nendpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\ngoal = {{ ned = [10.0, 10.0, -3.0] }}\n\
             [[vehicle]]\nendpoint = \"udpin:127.0.0.1:1\"\nsysid = 2\ngoal = {{ ned = [10.0, 20.0, -12.0] }}\n",
            policy_dir()
        );
        Config::resolve(
            FileConfig::parse(&text, Path::new("s.toml")).unwrap(),
            Path::new("s.toml"),
        )
        .map(|c| {
            c.vehicles
                .iter()
                .map(|v| v.cruise_ceiling)
                .collect::<Vec<_>>()
        })
    };
    assert_eq!(resolve("").unwrap(), [6.0, 13.0]);
    assert_eq!(resolve("cruise_headroom = 2.5").unwrap(), [7.5, 14.5]);
    assert_eq!(
        resolve("cruise_headroom = inf").unwrap(),
        [f32::INFINITY; 2]
    );
    for bad in ["-1.0", "nan"] {
        let p = problems_with(&format!("cruise_headroom = {bad}"), "");
        assert_eq!(p.len(), 1, "{bad}: {p:?}");
        assert_eq!(p[0].0, "daemon.cruise_headroom", "{p:?}");
    }
}

#[test]
fn a_take_off_above_the_fences_ceiling_is_refused_once_with_its_key() {
    // The default fence: 2-20 m, margin 1 m.
    let p = problems_with("takeoff_alt = 500.0", "");
    assert_eq!(p.len(), 1, "{p:?}");
    assert_eq!(p[0].0, "daemon.takeoff_alt", "{p:?}");
    assert!(p[0].1.contains("at most 19 m"), "{p:?}");
    assert!(problems_with("takeoff_alt = 19.0", "").is_empty());
    // A lower ceiling bounds it too, and a vehicle's own value is its own key.
    let p = problems_with("takeoff_alt = 8.0", "[safety.geofence]\nalt_max = 8.0");
    assert_eq!(p.len(), 1, "{p:?}");
    assert_eq!(p[0].0, "daemon.takeoff_alt", "{p:?}");
    let text = format!(
        "[daemon]\npolicy = {:?}\n[[vehicle]]\nendpoint = \"udpin:127.0.0.1:0\"\nsysid = 1\n\
         goal = {{ ned = [10.0, 10.0, -5.0] }}\ntakeoff_alt = 25.0\n",
        policy_dir()
    );
    let Err(ConfigError::Invalid { problems, .. }) = Config::resolve(
        FileConfig::parse(&text, Path::new("s.toml")).unwrap(),
        Path::new("s.toml"),
    ) else {
        panic!("a 25 m take-off under a 20 m fence resolved")
    };
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert_eq!(problems[0].0, "vehicle[0].takeoff_alt", "{problems:?}");
}
