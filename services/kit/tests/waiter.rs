//! A [`Waiter`] over real iceoryx2 listeners: woken by a sample, a deadline missed when none
//! comes, and a control loop's hop (wait, drain, publish) whose wait and drain allocate nothing
//! after warm-up, counted by `reckon_kit::alloc_count`.
//!
//! The publish allocates once: iceoryx2 0.10 puts each loaned sample's shared state in an `Rc`
//! (`ChunkMutSharedState::new`, 48 bytes, from the allocator's thread cache: no lock, no system
//! call), and every send loans. The test holds it to that one.

use reckon_ipc_types::{Pose, registry};
use reckon_kit::alloc_count::{Counting, allocations};
use reckon_kit::signals::StopFlag;
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, Wait, Waiter, Woken};
use std::time::Duration;

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn woken(wait: anyhow::Result<Wait>) -> Woken {
    match wait.expect("a wait") {
        Wait::Woken(woken) => woken,
        Wait::Stop => panic!("stopped"),
    }
}

/// Removes the test's runtime directory at the end, also when an assertion fails.
struct RemoveOnDrop(std::path::PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn a_waiter_wakes_on_samples_reports_missed_deadlines_and_allocates_nothing() {
    let prefix = Prefix::new(&format!("kitwaiter{}_", std::process::id())).unwrap();
    let _dir = RemoveOnDrop(reckon_kit::paths::runtime_dir(&prefix));
    let node = IpcNode::new(&prefix, "waiter-test").unwrap();
    {
        let mut poses_out = TopicPublisher::<Pose>::new(&node, registry::FUSED_POSE).unwrap();
        let poses_in =
            TopicSubscriber::<Pose>::new(&node, registry::FUSED_POSE, SubscriberOptions::LATEST)
                .unwrap();
        let mut echo_out = TopicPublisher::<Pose>::new(&node, registry::DEAD_RECKONING).unwrap();
        let echo_in = TopicSubscriber::<Pose>::new(
            &node,
            registry::DEAD_RECKONING,
            SubscriberOptions::LATEST,
        )
        .unwrap();
        let mut waiter = Waiter::with_stop(StopFlag::manual());
        let poses = waiter
            .attach_deadline(poses_in.listener(), Duration::from_millis(50))
            .unwrap();
        let echoes = waiter.attach(echo_in.listener()).unwrap();

        // Nothing published: the deadline passes, and says so once per deadline.
        let start = reckon_kit::monotonic_ns();
        let first = woken(waiter.wait(Duration::from_secs(5)));
        assert!(first.missed(poses) && !first.by(poses), "{first:?}");
        assert!(reckon_kit::monotonic_ns() - start >= 50_000_000);
        assert!(woken(waiter.wait(Duration::from_millis(5))).is_empty());

        // A sample wakes it, by its own source only, until it is drained.
        poses_out
            .publish(Pose::default(), reckon_kit::monotonic_ns())
            .unwrap();
        let by_pose = woken(waiter.wait(Duration::from_secs(5)));
        assert!(by_pose.by(poses) && !by_pose.missed(poses) && !by_pose.by(echoes));
        assert_eq!(poses_in.drain(|_| {}).unwrap(), 1);
        // Drained, and the deadline moved: a short wait finds nothing.
        assert!(woken(waiter.wait(Duration::from_millis(5))).is_empty());

        // A hop as a service makes it: wait, drain, publish on; then the other end's wake.
        // Returns the allocations in the publishes, and in the waits and drains.
        let mut hop = |index: u64| {
            let start = allocations();
            poses_out
                .publish(Pose::default(), reckon_kit::monotonic_ns())
                .unwrap();
            let published = allocations();
            let there = woken(waiter.wait(Duration::from_secs(5)));
            assert!(there.by(poses), "hop {index}: {there:?}");
            poses_in.drain(|_| {}).unwrap();
            let drained = allocations();
            echo_out
                .publish(Pose::default(), reckon_kit::monotonic_ns())
                .unwrap();
            let echoed = allocations();
            let back = woken(waiter.wait(Duration::from_secs(5)));
            assert!(back.by(echoes), "hop {index}: {back:?}");
            echo_in.drain(|_| {}).unwrap();
            let end = allocations();
            (
                (published - start) + (echoed - drained),
                (drained - published) + (end - echoed),
            )
        };
        for index in 0..100 {
            hop(index);
        }
        let (mut publishing, mut waiting) = (0, 0);
        for index in 100..2100 {
            let (published, waited) = hop(index);
            publishing += published;
            waiting += waited;
        }
        assert_eq!(
            waiting, 0,
            "{waiting} allocations in 4000 waits and drains after warm-up"
        );
        assert!(
            publishing <= 4000,
            "{publishing} allocations in 4000 publishes after warm-up (iceoryx2 makes one each)"
        );
    }
}
