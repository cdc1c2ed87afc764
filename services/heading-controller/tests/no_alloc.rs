//! The controller's step allocates nothing after warm-up: setpoints and poses through the PID,
//! counted by `reckon_kit::alloc_count`.

use reckon_heading_controller::mission::Controller;
use reckon_ipc_types::{HeadingSetpoint, Pose, SampleHeader, setpoint_mode};
use reckon_kit::alloc_count::{Counting, allocations};

#[global_allocator]
static ALLOCATOR: Counting = Counting;

#[test]
fn a_controller_step_allocates_nothing() {
    let mut controller = Controller::default();
    let step = |i: u64, controller: &mut Controller| {
        let now = 1_000_000_000 + i * 15_000_000;
        if i % 100 == 1 {
            controller
                .on_setpoint(&HeadingSetpoint {
                    header: SampleHeader {
                        sequence: i,
                        acquired_ns: now,
                        published_ns: now,
                    },
                    yaw_rad: 0.3 * ((i / 100) as f64).sin(),
                    speed_mm_s: 200.0,
                    deadline_ns: now + 10_000_000_000,
                    mode: setpoint_mode::HOLD_HEADING,
                    ..HeadingSetpoint::default()
                })
                .expect("a valid setpoint");
        }
        let pose = Pose {
            header: SampleHeader {
                sequence: i,
                acquired_ns: now,
                published_ns: now,
            },
            yaw_rad: 0.01 * (i as f64).cos(),
            valid: 1,
            ..Pose::default()
        };
        let _ = std::hint::black_box(controller.on_pose(&pose, now + 100_000));
    };
    for i in 1..=200 {
        step(i, &mut controller);
    }
    let before = allocations();
    for i in 201..=5200 {
        step(i, &mut controller);
    }
    let during = allocations() - before;
    assert_eq!(
        during, 0,
        "{during} allocations in 5000 steps after warm-up"
    );
}
