//! The estimator's step allocates nothing after warm-up: sensor frames, compass samples and the
//! checkpoint store, counted by `reckon_kit::alloc_count`.

use reckon_ipc_types::{Compass, Create2Sensors, SampleHeader};
use reckon_kit::alloc_count::{Counting, allocations};
use reckon_odometry::checkpoint_file::CheckpointFile;
use reckon_odometry::estimator::{Checkpoint, Estimator};

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn an_estimator_step_and_its_checkpoint_allocate_nothing() {
    let config = reckon_config::odometry::OdometryConfig::default();
    let mut estimator = Estimator::configured(&config);
    let dir = std::env::temp_dir().join(format!("reckon-noalloc-{}", std::process::id()));
    reckon_kit::paths::ensure_private_dir(&dir, false).unwrap();
    let mut file = CheckpointFile::open(&dir.join("odometry.checkpoint"), 0).unwrap();
    let mut step = |i: u64, estimator: &mut Estimator| {
        let now = 1_000_000_000 + i * 15_000_000;
        let counts = (i * 7) as u16;
        let frame = Create2Sensors {
            header: SampleHeader {
                sequence: i,
                acquired_ns: now,
                published_ns: now,
            },
            left_encoder_counts: counts,
            right_encoder_counts: counts.wrapping_add((i % 3) as u16),
            requested_left_mm_s: 200,
            requested_right_mm_s: 200,
            ..Create2Sensors::default()
        };
        let compass = Compass {
            header: SampleHeader {
                sequence: i,
                acquired_ns: now - 5_000_000,
                published_ns: now - 5_000_000,
            },
            yaw_rad: 0.001 * (i as f64).sin(),
            heading_deg: 0.0,
            yaw_variance_rad2: 0.0076,
            field_norm_ratio: 1.0,
            valid: 1,
            ..Compass::default()
        };
        estimator.on_compass(&compass);
        if let Some(estimates) = estimator.on_sensors(&frame) {
            std::hint::black_box(estimates);
        }
        file.store(&Checkpoint {
            estimator: *estimator,
            next_dead_reckoning_sequence: i,
            next_fused_sequence: i,
        });
    };
    for i in 1..=200 {
        step(i, &mut estimator);
    }
    let before = allocations();
    for i in 201..=5200 {
        step(i, &mut estimator);
    }
    let during = allocations() - before;
    drop(file);
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(
        during, 0,
        "{during} allocations in 5000 steps after warm-up"
    );
}
