//! One estimator step: a sensor sample through the glitch gates, dead reckoning and the EKF
//! prediction; and one compass update. Run with `cargo bench -p reckon-odometry`.

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use reckon_ipc_types::{Compass, Create2Sensors, link_state};
use reckon_odometry::estimator::Estimator;

fn step(c: &mut Criterion) {
    let mut estimator = Estimator::default();
    let mut sample = Create2Sensors {
        requested_left_mm_s: 200,
        requested_right_mm_s: 210,
        link_state: link_state::UP,
        ..Create2Sensors::default()
    };
    let mut t = 0u64;
    let mut counts = 0u16;
    c.bench_function("estimator step (sensor sample)", |b| {
        b.iter(|| {
            t += 15_000_000;
            counts = counts.wrapping_add(7);
            sample.header.acquired_ns = t;
            sample.left_encoder_counts = counts;
            sample.right_encoder_counts = counts.wrapping_add(counts / 50);
            black_box(estimator.on_sensors(black_box(&sample)))
        })
    });
    let mut compass = Compass {
        valid: 1,
        field_norm_ratio: 1.0,
        yaw_variance_rad2: 0.003,
        ..Compass::default()
    };
    c.bench_function("estimator compass update", |b| {
        b.iter(|| {
            t += 13_000_000;
            compass.header.acquired_ns = t;
            compass.yaw_rad = estimator.ekf.state[2] + 0.01;
            black_box(estimator.on_compass(black_box(&compass)))
        })
    });
}

criterion_group!(benches, step);
criterion_main!(benches);
