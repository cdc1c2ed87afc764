//! The reader's wait on a real pty: one wake-up per frame even at realtime priority on the
//! core that delivers the bytes, every byte read, a silent line times out and a closed one is
//! seen to go.

use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use reckon_serial_driver::port::{self, PortEvent};
use std::os::fd::OwnedFd;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn pty() -> (OwnedFd, PathBuf) {
    let pair = nix::pty::openpty(None, None).expect("openpty");
    let mut termios = tcgetattr(&pair.slave).expect("tcgetattr");
    cfmakeraw(&mut termios);
    tcsetattr(&pair.slave, SetArg::TCSANOW, &termios).expect("tcsetattr");
    let path = nix::unistd::ttyname(&pair.slave).expect("ttyname");
    (pair.master, path)
}

/// Voluntary context switches of the calling thread: how often it slept.
fn sleeps() -> u64 {
    reckon_kit::procfs::voluntary_switches_in(Path::new("/proc/thread-self/status"))
        .expect("voluntary_ctxt_switches")
}

/// This thread on core 0 only.
#[allow(unsafe_code)]
fn on_core_0() {
    // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET and sched_setaffinity get a valid
    // set of the size given, for this thread.
    let result = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(0, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    assert_eq!(
        result,
        0,
        "sched_setaffinity: {}",
        std::io::Error::last_os_error()
    );
}

/// This thread at SCHED_FIFO 40, as the shipped configuration runs the driver; false if not
/// permitted (then the test still counts, at normal priority).
fn realtime() -> bool {
    let param = libc::sched_param { sched_priority: 40 };
    #[allow(unsafe_code)]
    // SAFETY: sched_setscheduler on this thread with a valid parameter.
    let result = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    result == 0
}

#[test]
fn the_reader_wakes_once_per_frame_and_reads_every_byte() {
    const FRAMES: usize = 200;
    const FRAME: usize = 59;
    let (master, path) = pty();
    let port = port::open(&path).expect("open the pty");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();

    // The reader, as the driver's: realtime, on the core that the robot's bytes arrive on.
    let reader = std::thread::spawn(move || {
        on_core_0();
        let realtime = realtime();
        let wait = port::PortWait::new(&port).expect("epoll");
        let mut buffer = [0u8; 1024];
        let mut bytes = 0usize;
        let before = sleeps();
        ready_tx.send(()).unwrap();
        while bytes < FRAMES * FRAME {
            match wait.wait(1000).expect("wait") {
                PortEvent::Input => loop {
                    let count = port::read_ready(&port, &mut buffer).expect("read");
                    bytes += count;
                    if count < buffer.len() || !port::more_ready(&port) {
                        break;
                    }
                },
                PortEvent::Timeout => {
                    if done_rx.try_recv().is_ok() {
                        break;
                    }
                }
                PortEvent::Gone => panic!("the line went while the robot wrote"),
            }
        }
        (bytes, sleeps() - before, realtime)
    });
    ready_rx.recv().unwrap();
    // The robot, on the same core: a frame every 3 ms.
    on_core_0();
    std::thread::sleep(Duration::from_millis(50));
    let frame = [19u8; FRAME];
    for _ in 0..FRAMES {
        nix::unistd::write(&master, &frame).expect("write");
        std::thread::sleep(Duration::from_millis(3));
    }
    let _ = done_tx.send(());
    let (bytes, slept, realtime) = reader.join().expect("reader");
    assert_eq!(bytes, FRAMES * FRAME, "every byte read");
    eprintln!("the reader slept {slept} times for {FRAMES} frames (realtime: {realtime})");
    // One sleep per frame, and a few for anything else on a shared machine; a second sleep
    // per frame (on the kernel's worker) would be 400.
    assert!(
        slept <= FRAMES as u64 + FRAMES as u64 / 4,
        "the reader slept {slept} times for {FRAMES} frames (realtime: {realtime})"
    );
}

#[test]
fn a_silent_line_times_out_and_a_closed_one_is_gone() {
    let (master, path) = pty();
    let port = port::open(&path).expect("open the pty");
    let wait = port::PortWait::new(&port).expect("epoll");
    let mut buffer = [0u8; 64];

    assert_eq!(wait.wait(50).expect("wait"), PortEvent::Timeout);
    nix::unistd::write(&master, &[19, 5, 1, 2, 3]).expect("write");
    assert_eq!(wait.wait(1000).expect("wait"), PortEvent::Input);
    let count = port::read_ready(&port, &mut buffer).expect("read");
    assert_eq!(&buffer[..count], &[19, 5, 1, 2, 3]);
    assert!(!port::more_ready(&port));
    // Edge-triggered: nothing new, no event.
    assert_eq!(wait.wait(50).expect("wait"), PortEvent::Timeout);

    // The robot's end closes (the simulator died, the cable is out).
    drop(master);
    let event = wait.wait(1000).expect("wait");
    let gone = match event {
        PortEvent::Gone => true,
        // Readable: the read says it is over.
        PortEvent::Input => !matches!(port::read_ready(&port, &mut buffer), Ok(count) if count > 0),
        PortEvent::Timeout => false,
    };
    assert!(gone, "a closed line gave {event:?}");
}
