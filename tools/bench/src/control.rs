//! Controller benchmarks, offline in the simulator's physics: the paper's Test 1 open-loop and
//! closed-loop with the drift-making wheel mismatch, and a 90° step turn.

use crate::accuracy::{Conditions, PAPER_LIKE};
use crate::rig::Rig;
use reckon_ipc_types::{HeadingSetpoint, setpoint_mode};
use reckon_odometry::estimator::CalibrationPrior;
use reckon_odometry::kinematics::wrap_angle;
use reckon_sim::world::{World, WorldParams};

/// The drift-making wheel mismatch with 2 % wheel speed noise, a 75 Hz compass with 2° noise.
const CONDITIONS: Conditions = Conditions {
    diameter_scale: (1.004, 0.996),
    speed_noise: 0.02,
    slip: 0.0,
    glitch_rate: 0.0,
    ..PAPER_LIKE
};

/// The world, the estimator (with the compass) and the controller in a loop.
fn closed_loop(seed: u64) -> Rig {
    Rig::new(&CONDITIONS, seed, CalibrationPrior::default(), true)
}

/// Lateral deviation [m] at the end of Test 1 (75 mm/s, 65 s): open loop, closed loop.
pub fn test1_lateral_deviation() -> (f64, f64) {
    let mut open = World::new(WorldParams {
        seed: 7,
        left_diameter_scale: 1.004,
        right_diameter_scale: 0.996,
        speed_noise: 0.02,
        ..WorldParams::default()
    });
    open.command(75.0, 75.0);
    let steps = (65.0 / 0.015) as usize;
    for _ in 0..steps {
        open.step(0.015);
    }
    let mut closed = closed_loop(7);
    let setpoint = HeadingSetpoint {
        yaw_rad: 0.0,
        speed_mm_s: 75.0,
        mode: setpoint_mode::HOLD_HEADING,
        ..HeadingSetpoint::default()
    };
    closed
        .controller
        .on_setpoint(&setpoint)
        .expect("a valid setpoint");
    for _ in 0..steps {
        closed.step();
    }
    (open.y_m.abs(), closed.world.y_m.abs())
}

/// A 90° turn in place: (overshoot [deg], settling time to ±2° [s], steady-state error [deg]).
pub fn step_turn(gains: reckon_heading_controller::pid::PidGains) -> (f64, f64, f64) {
    let mut run = closed_loop(11);
    run.controller.gains = gains;
    let target = core::f64::consts::FRAC_PI_2;
    let setpoint = HeadingSetpoint {
        yaw_rad: target,
        mode: setpoint_mode::TURN_IN_PLACE,
        ..HeadingSetpoint::default()
    };
    run.controller
        .on_setpoint(&setpoint)
        .expect("a valid setpoint");
    let mut overshoot: f64 = 0.0;
    let mut settled_at = None;
    let mut errors = Vec::new();
    let steps = (6.0 / 0.015) as usize;
    for step in 0..steps {
        run.step();
        let error = wrap_angle(run.world.yaw_rad - target);
        overshoot = overshoot.max(error.to_degrees());
        if error.abs() > 2f64.to_radians() {
            settled_at = None;
        } else if settled_at.is_none() {
            settled_at = Some(step as f64 * 0.015);
        }
        if step >= steps - (1.0 / 0.015) as usize {
            errors.push(error.to_degrees());
        }
    }
    let steady = errors.iter().sum::<f64>() / errors.len() as f64;
    (
        overshoot.max(0.0),
        settled_at.unwrap_or(f64::NAN),
        steady.abs(),
    )
}

/// The Markdown section.
pub fn report() -> String {
    let (open, closed) = test1_lateral_deviation();
    use reckon_heading_controller::pid::PidGains;
    let (overshoot, settling, steady) = step_turn(PidGains::default());
    let mut tuning = String::from(
        "| kp | ki | kd | overshoot ° | settling s | steady-state ° |\n|---|---|---|---|---|---|\n",
    );
    for kp in [1.0, 2.0, 3.0, 5.0, 8.0] {
        for (ki, kd) in [(0.0, 0.0), (0.4, 0.0), (0.4, 0.15), (0.4, 0.4)] {
            let gains = PidGains {
                kp,
                ki,
                kd,
                ..PidGains::default()
            };
            let (o, t, e) = step_turn(gains);
            tuning.push_str(&format!(
                "| {kp} | {ki} | {kd} | {o:.2} | {t:.2} | {e:.2} |\n"
            ));
        }
    }
    format!(
        "| Test 1 (75 mm/s, 65 s), wheels ×1.004 / ×0.996 | lateral deviation at the end |\n|---|---|\n\
| open loop (Drive Direct 75/75) | {:.3} m |\n| closed loop (PID on the fused heading, compass 2° noise) | {:.4} m |\n| ratio | {:.0}× smaller |\n\n\
| 90° turn in place (step test) | |\n|---|---|\n| overshoot | {overshoot:.2}° |\n| settling time to ±2° | {settling:.2} s |\n| steady-state error (mean of the last 1 s) | {steady:.2}° |\n\n\
Gains (defaults of `PidGains`, chosen from the sweep below): kp 5.0, ki 0.4, kd 0.15 (derivative on the \
measurement), |yaw rate| ≤ 1.5 rad/s, |yaw accel| ≤ 6 rad/s², integral contribution ≤ 0.3 rad/s. \
The sweep (same 90° step): low kp ends short of the target, because small yaw rates fall inside the \
Create's 28.5 mm/s speed quantisation (a dead band); kp 8 overshoots without enough kd; kp 5 with kd 0.15 \
settles fastest without overshoot. ki removes the hold-heading offset the wheel mismatch causes.\n\n{tuning}",
        open,
        closed,
        open / closed.max(1e-9),
    )
}
