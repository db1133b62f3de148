//! Scene files: round trips, and every kind of bad file refused naming file, line and field.

use super::*;
use crate::scene::{SceneSpec, generate};

#[test]
fn generated_scenes_round_trip_exactly() {
    for kind in SceneKind::PAPER {
        let s = generate(&SceneSpec::new(kind, 0.5, 8, 5)).unwrap();
        let back = parse(&to_toml(&s), Path::new("mem.toml")).unwrap();
        assert_eq!(back, s, "{kind}");
    }
}

#[test]
fn save_and_load_through_a_file() {
    let s = generate(&SceneSpec::new(SceneKind::Cluttered, 0.25, 4, 9)).unwrap();
    let dir = std::env::temp_dir().join(format!("swarmpilot-scene-{}", std::process::id()));
    // A folder that does not exist yet: saving makes it.
    let path = dir.join("maps/s.toml");
    save(&s, &path).unwrap();
    assert_eq!(load(&path).unwrap(), s);
    std::fs::remove_dir_all(&dir).unwrap();
}

const GOOD: &str = r#"
format = 1
name = "t"
[arena]
size_x = 50.0
size_y = 50.0
floor = 2.0
ceiling = 20.0
[[obstacles]]
shape = "cylinder"
x = 10.0
y = 10.0
radius = 1.0
height = 10.0
[[obstacles]]
shape = "box"
x = 20.0
y = 20.0
half_x = 1.0
half_y = 2.0
height = 10.0
[[drones]]
start = [3.0, 3.0, 5.0]
goal = [45.0, 45.0, 5.0]
"#;

fn err(text: &str) -> SceneFileError {
    parse(text, Path::new("maps/bad.toml")).unwrap_err()
}

#[test]
fn good_file_loads() {
    let s = parse(GOOD, Path::new("good.toml")).unwrap();
    assert_eq!(s.obstacles.len(), 2);
    assert_eq!(s.starts[0], Vec3::new(3.0, 3.0, -5.0));
    assert_eq!(s.origin, GeoOrigin::default());
}

#[test]
fn malformed_files_name_file_field_and_problem() {
    let cases: &[(&str, &str, &str)] = &[
        (
            r#"radius = 1.0"#,
            r#"radius = "big""#,
            "obstacles[0].radius",
        ),
        (r#"radius = 1.0"#, r#"radius = -1.0"#, "obstacles[0].radius"),
        // Wholly outside the 50 m arena: a slip, not a map.
        (r#"x = 10.0"#, r#"x = 1e30"#, "obstacles[0]"),
        (r#"x = 10.0"#, r#"x = -1.5"#, "obstacles[0]"),
        (r#"radius = 1.0"#, r#"radiuss = 1.0"#, "obstacles[0]"),
        (r#"radius = 1.0"#, r#"half_x = 1.0"#, "obstacles[0].half_x"),
        (
            r#"shape = "box""#,
            r#"shape = "sphere""#,
            "obstacles[1].shape",
        ),
        (r#"half_y = 2.0"#, r#"yaw = 0.1"#, "obstacles[1].half_y"),
        (r#"ceiling = 20.0"#, r#"ceiling = 1.0"#, "arena.ceiling"),
        (r#"format = 1"#, r#"format = 2"#, "format"),
        (
            r#"goal = [45.0, 45.0, 5.0]"#,
            r#"goal = [45.0, 45.0]"#,
            "drones[0].goal",
        ),
        (
            r#"goal = [45.0, 45.0, 5.0]"#,
            r#"goal = [10.0, 10.0, 5.0]"#,
            "drones[0].goal",
        ),
        (
            r#"start = [3.0, 3.0, 5.0]"#,
            r#"start = [3.0, 3.0, 50.0]"#,
            "drones[0].start",
        ),
        (r#"size_y = 50.0"#, r#""#, "arena"),
        // On the floor, on a wall, a hair under the ceiling: a drone there touches it.
        (
            r#"start = [3.0, 3.0, 5.0]"#,
            r#"start = [3.0, 3.0, 2.0]"#,
            "drones[0].start",
        ),
        (
            r#"start = [3.0, 3.0, 5.0]"#,
            r#"start = [0.0, 3.0, 5.0]"#,
            "drones[0].start",
        ),
        (
            r#"goal = [45.0, 45.0, 5.0]"#,
            r#"goal = [45.0, 49.9, 5.0]"#,
            "drones[0].goal",
        ),
        // Where it starts, or 2 m away: its episode would be over before it flies.
        (
            r#"goal = [45.0, 45.0, 5.0]"#,
            r#"goal = [3.0, 3.0, 5.0]"#,
            "drones[0].goal",
        ),
        (
            r#"goal = [45.0, 45.0, 5.0]"#,
            r#"goal = [3.0, 3.0, 7.0]"#,
            "drones[0].goal",
        ),
        (
            r#"goal = [45.0, 45.0, 5.0]"#,
            r#"goal = [45.0, 45.0, 19.9]"#,
            "drones[0].goal",
        ),
        // 5 m above the 10 m cylinder: clear of it, but the drone takes off inside it.
        (
            r#"start = [3.0, 3.0, 5.0]"#,
            r#"start = [10.0, 10.0, 15.0]"#,
            "drones[0].start",
        ),
    ];
    for (from, to, field) in cases {
        assert!(GOOD.contains(from));
        let text = GOOD.replacen(from, to, 1);
        let e = err(&text);
        let msg = e.to_string();
        // The changed line, or its table's header (a key missing from the table).
        let lines: Vec<&str> = GOOD.lines().collect();
        let changed = lines.iter().position(|l| l == from).unwrap();
        let header = lines[..changed].iter().rposition(|l| l.starts_with('['));
        let named = |l: usize| msg.starts_with(&format!("maps/bad.toml:{}:", l + 1));
        assert!(named(changed) || header.is_some_and(named), "{msg}");
        assert!(
            e.field().is_some_and(|f| f.starts_with(field)),
            "wanted field {field}, got: {msg}"
        );
    }
    let e = err("format = 1\nname = \"x\"\n[arena\n");
    assert!(e.to_string().contains("maps/bad.toml:3"), "{e}");
}

#[test]
fn obstacles_that_would_fill_the_grid_past_its_bound_are_refused() {
    // A 2 km arena is 400 x 400 cells of 5 m: each of these covers all 160,000.
    let mut text = GOOD
        .replace("size_x = 50.0", "size_x = 2000.0")
        .replace("size_y = 50.0", "size_y = 2000.0");
    for _ in 0..200 {
        text += "[[obstacles]]\nshape = \"cylinder\"\nx = 1000.0\ny = 1000.0\n\
                 radius = 1e9\nheight = 10.0\n";
    }
    let e = err(&text);
    // The file's two small obstacles, then 104 of these fit under 2^24 entries.
    assert_eq!(e.field(), Some("obstacles[106]"), "{e}");
    assert!(e.to_string().contains("160000"), "{e}");
}

#[test]
fn more_drones_than_an_environment_holds_are_refused() {
    let drone = "[[drones]]\nstart = [3.0, 3.0, 5.0]\ngoal = [45.0, 45.0, 5.0]\n";
    let text = GOOD.to_string() + &drone.repeat(crate::env::MAX_DRONES);
    assert_eq!(err(&text).field(), Some("drones"));
}

#[test]
fn drones_closer_than_the_generators_spacing_are_refused_at_their_line() {
    let drone = |start: [f32; 3], goal: [f32; 3]| {
        format!("[[drones]]\nstart = {start:?}\ngoal = {goal:?}\n")
    };
    let base_lines = GOOD.lines().count();
    // 2 m from drones[0]'s start across the ground, though 7 m from it in the air.
    let text = GOOD.to_string() + &drone([3.0, 5.0, 12.0], [45.0, 30.0, 5.0]);
    let e = err(&text);
    assert_eq!(e.field(), Some("drones[1].start"), "{e}");
    let msg = e.to_string();
    assert!(
        msg.starts_with(&format!("maps/bad.toml:{}:", base_lines + 2))
            && msg.contains("drones[0].start")
            && msg.contains("3 m apart"),
        "{msg}"
    );
    let text = GOOD.to_string() + &drone([3.0, 20.0, 5.0], [44.0, 43.0, 9.0]);
    let e = err(&text);
    assert_eq!(e.field(), Some("drones[1].goal"), "{e}");
    assert!(
        e.to_string()
            .starts_with(&format!("maps/bad.toml:{}:", base_lines + 3)),
        "{e}"
    );
    // Exactly the spacing apart is fine.
    let text = GOOD.to_string() + &drone([3.0, 6.0, 5.0], [45.0, 42.0, 5.0]);
    assert_eq!(parse(&text, Path::new("ok.toml")).unwrap().drones(), 2);
}

#[test]
fn missing_file_names_the_path() {
    let e = load(Path::new("/nonexistent/scene.toml")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/scene.toml: cannot read"),
        "{e}"
    );
}
