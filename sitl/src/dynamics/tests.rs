//! The airframe model's tests: the velocity lag, limits, latency, drag, position mode,
//! take-off and landing, NaN commands, randomised parameters, noise.

use super::*;
use crate::rng;

fn quiet() -> VehicleParams {
    VehicleParams {
        noise_accel: 0.0,
        drag: 0.0,
        latency: 0.0,
        ..VehicleParams::default()
    }
}

fn run(v: &mut Vehicle, seconds: f32) {
    let mut r = rng::stream(0, 0);
    for _ in 0..(seconds / 0.01).round() as usize {
        v.step(0.01, &mut r);
    }
}

#[test]
fn first_order_velocity_response() {
    let mut p = quiet();
    p.max_accel_h = 100.0;
    let mut v = Vehicle::new(p, Vec3::new(0.0, 0.0, -10.0));
    v.command(Command::Velocity(Vec3::new(2.0, 0.0, 0.0)))
        .unwrap();
    run(&mut v, p.tau);
    // After one time constant a first-order system covers 1 - 1/e of the step.
    let expect = 2.0 * (1.0 - (-1.0f32).exp());
    assert!((v.vel.x - expect).abs() < 0.03, "{} vs {expect}", v.vel.x);
    run(&mut v, 3.0);
    assert!((v.vel.x - 2.0).abs() < 1e-3);
}

#[test]
fn limits_speed_and_acceleration() {
    let p = quiet();
    let mut v = Vehicle::new(p, Vec3::new(0.0, 0.0, -10.0));
    v.command(Command::Velocity(Vec3::new(30.0, 30.0, -30.0)))
        .unwrap();
    let mut r = rng::stream(0, 0);
    for _ in 0..500 {
        v.step(0.01, &mut r);
        let h = (v.accel.x.powi(2) + v.accel.y.powi(2)).sqrt();
        assert!(h <= p.max_accel_h + 1e-3);
    }
    let h = (v.vel.x.powi(2) + v.vel.y.powi(2)).sqrt();
    assert!((h - p.max_speed_h).abs() < 1e-2, "{h}");
    assert!((v.vel.z + p.max_speed_v).abs() < 1e-2);
}

#[test]
fn latency_delays_the_response() {
    let p = VehicleParams {
        latency: 0.1,
        ..quiet()
    };
    let mut v = Vehicle::new(p, Vec3::new(0.0, 0.0, -10.0));
    v.command(Command::Velocity(Vec3::new(2.0, 0.0, 0.0)))
        .unwrap();
    run(&mut v, 0.09);
    assert_eq!(v.vel.x, 0.0);
    run(&mut v, 0.05);
    assert!(v.vel.x > 0.0);
}

#[test]
fn drag_slows_below_the_setpoint() {
    let p = VehicleParams {
        drag: 0.05,
        ..quiet()
    };
    let mut v = Vehicle::new(p, Vec3::new(0.0, 0.0, -10.0));
    v.command(Command::Velocity(Vec3::new(5.0, 0.0, 0.0)))
        .unwrap();
    run(&mut v, 5.0);
    assert!(v.vel.x < 4.9 && v.vel.x > 4.0, "{}", v.vel.x);
}

#[test]
fn position_mode_converges_and_hold_stays() {
    let mut v = Vehicle::new(quiet(), Vec3::new(0.0, 0.0, -5.0));
    v.command(Command::Position(Vec3::new(10.0, -4.0, -8.0)))
        .unwrap();
    run(&mut v, 15.0);
    assert!(
        (v.pos - Vec3::new(10.0, -4.0, -8.0)).length() < 0.05,
        "{:?}",
        v.pos
    );
    v.command(Command::Hold).unwrap();
    run(&mut v, 5.0);
    assert!((v.pos - Vec3::new(10.0, -4.0, -8.0)).length() < 0.05);
}

#[test]
fn takeoff_then_land() {
    let mut v = Vehicle::new(quiet(), Vec3::new(3.0, 4.0, 0.0));
    assert!(v.on_ground());
    run(&mut v, 1.0);
    assert!(v.on_ground(), "idle on the ground stays put");
    v.command(Command::Takeoff(5.0)).unwrap();
    run(&mut v, 8.0);
    assert!((v.altitude() - 5.0).abs() < 0.1, "{}", v.altitude());
    assert!(
        matches!(v.active(), Active::Position(..)),
        "takeoff ends in hold"
    );
    v.command(Command::Land).unwrap();
    run(&mut v, 12.0);
    assert!(v.on_ground());
    assert_eq!(v.active(), Active::Idle);
    assert!((v.pos.x - 3.0).abs() < 0.05 && (v.pos.y - 4.0).abs() < 0.05);
}

#[test]
fn nan_commands_are_refused() {
    let mut v = Vehicle::new(quiet(), Vec3::new(0.0, 0.0, -5.0));
    assert_eq!(
        v.command(Command::Velocity(Vec3::new(f32::NAN, 0.0, 0.0))),
        Err(NonFinite)
    );
    assert_eq!(v.command(Command::Takeoff(f32::INFINITY)), Err(NonFinite));
    run(&mut v, 1.0);
    assert!(v.pos.is_finite());
}

#[test]
fn randomised_parameters_stay_in_their_ranges() {
    let ranges = ParamRanges::default();
    let mut r = rng::stream(4, 0);
    let draws: Vec<VehicleParams> = (0..500).map(|_| ranges.sample(&mut r)).collect();
    let within = |v: f32, (lo, hi): (f32, f32)| v >= lo && v <= hi;
    for p in &draws {
        assert!(within(p.tau, ranges.tau) && within(p.latency, ranges.latency));
        assert!(
            within(p.max_accel_h, ranges.max_accel_h) && within(p.max_speed_h, ranges.max_speed_h)
        );
        assert!(within(p.noise_accel, ranges.noise_accel));
    }
    let spread = |f: fn(&VehicleParams) -> f32| {
        let v: Vec<f32> = draws.iter().map(f).collect();
        v.iter().copied().fold(f32::MIN, f32::max) - v.iter().copied().fold(f32::MAX, f32::min)
    };
    assert!(
        spread(|p| p.tau) > 0.2 && spread(|p| p.latency) > 0.07,
        "draws cover the ranges"
    );
    let fixed = ParamRanges::fixed(VehicleParams::default());
    assert_eq!(fixed.sample(&mut r), VehicleParams::default());
}

#[test]
fn noise_is_deterministic_for_a_seed() {
    let p = VehicleParams::default();
    let fly = |seed| {
        let mut v = Vehicle::new(p, Vec3::new(0.0, 0.0, -5.0));
        v.command(Command::Velocity(Vec3::new(1.0, 1.0, 0.0)))
            .unwrap();
        let mut r = rng::stream(seed, 3);
        for _ in 0..200 {
            v.step(0.02, &mut r);
        }
        v.pos
    };
    assert_eq!(fly(1), fly(1));
    assert_ne!(fly(1), fly(2));
}
