//! SIGTERM ends a [`Waiter`]'s wait (its own binary: the signal may land on any thread).

use reckon_kit::{Wait, Waiter};
use std::time::Duration;

#[test]
fn a_stop_flag_set_by_sigterm_ends_the_wait() {
    let mut waiter = Waiter::new().unwrap();
    waiter.attach_interval(Duration::from_secs(60)).unwrap();
    let me = nix::unistd::getpid();
    let killer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(100));
        nix::sys::signal::kill(me, nix::sys::signal::Signal::SIGTERM).unwrap();
    });
    let start = std::time::Instant::now();
    let mut ended = None;
    // A signal taken by the other thread is seen at the end of the wait: a 1 s bound here.
    while start.elapsed() < Duration::from_secs(10) {
        if waiter.wait(Duration::from_secs(1)).unwrap() == Wait::Stop {
            ended = Some(start.elapsed());
            break;
        }
    }
    killer.join().unwrap();
    assert!(ended.is_some(), "SIGTERM did not stop the wait");
}
