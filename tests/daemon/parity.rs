//! Flight observations against training observations, token by token: the daemon's tokens
//! (its `obs_log`, built from MAVLink telemetry) against the simulator core's `Encoder` fed
//! what training would feed it, from the SITL's true states at the instants the telemetry
//! was measured, with the core's bookkeeping of last actions, rewards and arrivals.

use std::collections::HashMap;

use swarmpilot_sitl::task::{DroneView, Encoder, RewardTerms, TaskConfig, TokenLayout};

use super::*;

/// What a field may differ by, and why. Telemetry is quantised (GLOBAL_POSITION_INT:
/// 1e-7 deg, about 1.1 cm; mm of altitude; cm/s), and the truth is taken at the instant
/// the daemon's sample was measured, so latency does not enter.
const TOLERANCES: [(&str, std::ops::Range<usize>, f32); 10] = [
    ("valid", 0..1, 0.0),
    ("is_ego", 1..2, 0.0),
    ("rel_pos", 2..5, 0.03),
    ("vel", 5..8, 0.015),
    ("dist", 8..9, 0.03),
    ("last_action", 9..12, 1e-5),
    // The progress term over two positions' quantisation, and the clearance term.
    ("last_reward", 12..13, 0.05),
    ("arrived", 13..14, 0.0),
    ("altitude", 14..15, 0.01),
    // Farther than training by at most this, or than a scan from the daemon's quantised
    // position (a ray that grazes an edge or a roof flips with millimetres); nearer by any
    // amount: the daemon also fuses the autopilot's own OBSTACLE_DISTANCE (72 bins of 5
    // degrees), which sees what falls in a bin and not on the ray (both counted below).
    ("ranges", 15..31, 0.1),
];
const RANGES: usize = TOLERANCES.len() - 1;

/// The tolerance of the field `name`.
fn tolerance(name: &str) -> f32 {
    TOLERANCES
        .iter()
        .find(|t| t.0 == name)
        .expect("a field of TOLERANCES")
        .2
}

/// The core's bookkeeping of one drone between ticks (sitl/src/env.rs's, from the truth).
#[derive(Clone, Copy, Default)]
struct Core {
    flew: bool,
    arrived: bool,
    prev_dist: f32,
    last_action: [f32; 3],
    last_reward: f32,
}

/// The training token that flight token `t` describes: the same slot for the ego token and
/// padding, else the neighbour whose relative position is nearest (two neighbours at the
/// same distance to within the telemetry's centimetre can swap slots).
fn matching<'a>(g: &[f32], t: usize, tokens: &[&'a [f32]]) -> &'a [f32] {
    if t == 0 || g[TokenLayout::VALID] == 0.0 {
        return tokens[t];
    }
    let gap = |e: &[f32]| -> f32 {
        (TokenLayout::REL_POS..TokenLayout::REL_POS + 3)
            .map(|x| (g[x] - e[x]).powi(2))
            .sum()
    };
    tokens[1..]
        .iter()
        .copied()
        .filter(|e| e[TokenLayout::VALID] == 1.0)
        .min_by(|a, b| gap(a).total_cmp(&gap(b)))
        .unwrap_or(tokens[t])
}

#[test]
fn flight_tokens_are_the_tokens_training_would_see() {
    let mut s = spec("parity", Flavour::Px4, SceneKind::Forest, 0.25, 4, 21);
    s.model = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/dtppo");
    let log = s.out_dir.join("obs.jsonl");
    let rig = rig(&s, AutopilotConfig::default()).unwrap();
    rig.sitl.record_truth();
    let scene = rig.scene.clone();
    let path = log.clone();
    let f = fly_rig(rig, move |file| file.daemon.obs_log = Some(path));
    let cfg = Config::resolve(f.rig.file.clone(), Path::new("<test>")).unwrap();
    let summary = f.daemon.join().unwrap().unwrap();
    check_clean_flight(&summary, &f.rig.sitl);

    let task = TaskConfig::default();
    let (world, sensor, w) = (scene.world(), task.sensor.clone(), task.reward);
    let n = cfg.vehicles.len();
    let truth: Vec<HashMap<u32, (Vec3, Vec3)>> = (0..n)
        .map(|i| {
            f.rig
                .sitl
                .truth(i)
                .iter()
                .map(|t| (t.boot_ms, (t.pos, t.vel)))
                .collect()
        })
        .collect();
    let mut enc = Encoder::new(&task);
    let (sl, k) = (task.step_obs_len(), sensor.rays());
    let mut core = vec![Core::default(); n];
    let mut worst = [0.0f32; TOLERANCES.len()];
    let (mut compared, mut skipped) = (0usize, 0usize);
    let (mut nearer, mut flipped, mut at_radius) = (Vec::new(), 0usize, 0usize);
    let mut prev: Option<serde_json::Value> = None;
    for line in std::fs::read_to_string(&log).unwrap().lines() {
        let tick: serde_json::Value = serde_json::from_str(line).unwrap();
        let vs = tick["vehicles"].as_array().unwrap();
        let phase = |v: &serde_json::Value| v["phase"].as_str().unwrap().to_string();
        let states: Option<Vec<(Vec3, Vec3)>> = vs
            .iter()
            .enumerate()
            .map(|(i, v)| truth[i].get(&(v["boot_ms"].as_u64()? as u32)).copied())
            .collect();
        let Some(states) = states else {
            prev = Some(tick);
            continue;
        };
        // The core's bookkeeping, on the daemon's schedule (when each flight began and
        // ended is the daemon's business; what the tokens say about it is the contract's).
        let mut views = vec![DroneView::default(); n];
        for i in 0..n {
            let (pos, vel) = states[i];
            let goal = cfg.vehicles[i].goal;
            let dist = pos.distance(goal);
            let flying = phase(&vs[i]) == "flying";
            let before = prev.as_ref().map(|p| &p["vehicles"][i]);
            let acted =
                before.and_then(|b| serde_json::from_value::<[f32; 3]>(b["action"].clone()).ok());
            let c = &mut core[i];
            if flying && !c.flew {
                *c = Core {
                    flew: true,
                    prev_dist: dist,
                    ..Core::default()
                };
            } else if c.flew && !c.arrived {
                let mut r = vec![0.0; k];
                world.scan(&sensor, pos, &mut r);
                let min = r.iter().copied().fold(sensor.max_range(), f32::min);
                // The daemon judged arrival on a sample quantised to ~1 cm: within 3 cm of
                // the goal sphere, its call (still flying, or not) decides.
                let band = if flying { -0.03 } else { 0.03 };
                let reached = dist < task.goal_radius + band;
                let terms = RewardTerms::compute(
                    &w,
                    c.prev_dist - dist,
                    reached,
                    0,
                    min / sensor.max_range(),
                );
                c.last_reward = terms.total();
                if let Some(a) = acted {
                    c.last_action = a;
                }
                c.prev_dist = dist;
                c.arrived = !flying;
                assert!(
                    flying || reached,
                    "vehicle {i} stopped flying away from its goal"
                );
            } else if c.arrived {
                // Done drones earn nothing and act no more (the arrival step was shown once).
                (c.last_action, c.last_reward) = ([0.0; 3], 0.0);
            }
            views[i] = DroneView {
                pos,
                vel,
                goal,
                last_action: c.last_action,
                last_reward: c.last_reward,
                arrived: c.arrived,
                visible: -pos.z > 0.5,
            };
        }
        // Near the ground, whether a vehicle counts as airborne is its landed state's call.
        if states.iter().any(|(p, _)| (0.05..=0.5).contains(&-p.z)) {
            skipped += 1;
            prev = Some(tick);
            continue;
        }
        let mut ranges = vec![0.0; n * k];
        for i in 0..n {
            world.scan(&sensor, views[i].pos, &mut ranges[i * k..(i + 1) * k]);
        }
        let mut want = vec![0.0; n * sl];
        enc.encode_all(&views, &ranges, &mut want);
        for (i, v) in vs.iter().enumerate() {
            if phase(v) != "flying" {
                continue;
            }
            let got: Vec<f32> = serde_json::from_value(v["obs"].clone()).unwrap();
            let want = &want[i * sl..(i + 1) * sl];
            let d = task.layout().width();
            // Where the daemon believed the drone was: its goal less the token's rel_pos.
            let rel = Vec3::new(got[2], got[3], got[4]);
            let mut own = vec![0.0; k];
            world.scan(&sensor, views[i].goal - rel, &mut own);
            let tokens: Vec<&[f32]> = want.chunks(d).collect();
            for (t, g) in got.chunks(d).enumerate() {
                let e = matching(g, t, &tokens);
                // A neighbour within the distance tolerance of the radius is in range for
                // one side and out for the other (the daemon's positions are the truth to a
                // few centimetres): no token to compare.
                let at_edge = |tok: &[f32]| {
                    tok[TokenLayout::VALID] == 1.0
                        && tok[TokenLayout::DIST] > task.neighbour_radius - tolerance("dist")
                };
                let other = g[TokenLayout::VALID] != e[TokenLayout::VALID]
                    || (TokenLayout::REL_POS..TokenLayout::REL_POS + 3)
                        .any(|x| (g[x] - e[x]).abs() > tolerance("rel_pos"));
                if t > 0 && other && (at_edge(g) || at_edge(e)) {
                    at_radius += 1;
                    continue;
                }
                for (f, (name, range, tol)) in TOLERANCES.iter().enumerate() {
                    let fields = range.clone().filter(|&x| t == 0 || x < TokenLayout::RANGES);
                    for x in fields {
                        let diff = if f == RANGES {
                            let quantised = own[x - TokenLayout::RANGES];
                            if g[x] < e[x].min(quantised) - 0.01 {
                                nearer.push(e[x] - g[x]);
                            }
                            if (g[x] - e[x]).abs() > 0.1 && (g[x] - quantised).abs() <= 0.1 {
                                flipped += 1;
                            }
                            g[x] - e[x].max(quantised)
                        } else {
                            (g[x] - e[x]).abs()
                        };
                        worst[f] = worst[f].max(diff);
                        assert!(
                            diff <= *tol,
                            "tick {} vehicle {i} token {t} {name}[{}]: flight {} training {} (tolerance {tol})\nflight   {g:?}\ntraining {e:?}",
                            tick["tick"],
                            x - range.start,
                            g[x],
                            e[x]
                        );
                    }
                }
            }
            compared += 1;
        }
        prev = Some(tick);
    }
    println!(
        "compared {compared} drone-ticks ({skipped} ticks near the ground skipped); largest differences:"
    );
    for ((name, _, tol), w) in TOLERANCES.iter().zip(worst) {
        println!("  {name:12} {w:.5} (tolerance {tol})");
    }
    nearer.sort_by(f32::total_cmp);
    println!(
        "  rays the fused sensor read nearer: {} of {} (median {:.2} m, largest {:.2} m)",
        nearer.len(),
        compared * k,
        nearer.get(nearer.len() / 2).copied().unwrap_or(0.0),
        nearer.last().copied().unwrap_or(0.0)
    );
    println!("  rays that read as from the daemon's quantised position, not the truth: {flipped}");
    println!("  neighbour tokens skipped at the radius's edge: {at_radius}");
    assert!(compared > 200, "only {compared} drone-ticks compared");
    assert!(
        core.iter().all(|c| c.arrived),
        "every drone's arrival was followed through"
    );
}
