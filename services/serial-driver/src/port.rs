//! The serial port and what the driver's two threads share around it (I/O).

use anyhow::Context;
use reckon_ipc_types::link_state;
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::io::Write;
use std::os::fd::{AsRawFd, BorrowedFd};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU32, Ordering};
use std::sync::{Barrier, Mutex};
use std::time::Duration;

use crate::frames::LatchStamp;
use crate::oi;

/// What the reader and the command thread share.
#[derive(Debug)]
pub struct Shared {
    writer: Mutex<Option<TTYPort>>,
    link: AtomicU8,
    wheel_dropped: AtomicBool,
    stop: AtomicBool,
    /// The safe-stop latch as the command thread holds it, and the commands it ignored.
    latched: AtomicBool,
    ignored_latched: AtomicU32,
    /// Both threads meet here twice: once every port is open, and once the process may use
    /// the serial port (at once, or when promoted from a warm standby).
    pub start: Barrier,
}

impl Default for Shared {
    fn default() -> Self {
        Self {
            writer: Mutex::new(None),
            link: AtomicU8::new(link_state::CONNECTING),
            wheel_dropped: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            latched: AtomicBool::new(false),
            ignored_latched: AtomicU32::new(0),
            start: Barrier::new(2),
        }
    }
}

impl Shared {
    /// Writes to the robot if the port is open; a failed write is the reader's to notice.
    /// Returns once the kernel has the bytes: waiting for them to leave the UART too
    /// (`tcdrain`) would block the command thread for their transmission time.
    pub fn write(&self, bytes: &[u8]) -> bool {
        self.with_port(|port| port.write_all(bytes))
    }

    fn with_port(&self, io: impl FnOnce(&mut TTYPort) -> std::io::Result<()>) -> bool {
        let Ok(mut guard) = self.writer.lock() else {
            return false;
        };
        guard.as_mut().is_some_and(|port| io(port).is_ok())
    }

    /// The port to write to (`None`: it is closed).
    pub fn set_writer(&self, port: Option<TTYPort>) {
        if let Ok(mut writer) = self.writer.lock() {
            *writer = port;
        }
    }

    /// The link's state (`reckon_ipc_types::link_state`).
    pub fn link(&self) -> u8 {
        self.link.load(Ordering::Relaxed)
    }

    /// The reader saw the link change.
    pub fn set_link(&self, state: u8) {
        self.link.store(state, Ordering::Relaxed);
    }

    /// A wheel is down, as the robot last said.
    pub fn wheel_dropped(&self) -> bool {
        self.wheel_dropped.load(Ordering::Relaxed)
    }

    /// The reader's latest wheel-drop state.
    pub fn set_wheel_dropped(&self, dropped: bool) {
        self.wheel_dropped.store(dropped, Ordering::Relaxed);
    }

    /// The command thread's latch, for the reader to stamp on frames.
    pub fn latch_stamp(&self) -> LatchStamp {
        LatchStamp {
            latched: self.latched.load(Ordering::Relaxed),
            commands_ignored: self.ignored_latched.load(Ordering::Relaxed),
        }
    }

    /// The command thread's latch changed (or its count of ignored commands).
    pub fn set_latch_stamp(&self, stamp: LatchStamp) {
        self.latched.store(stamp.latched, Ordering::Relaxed);
        self.ignored_latched
            .store(stamp.commands_ignored, Ordering::Relaxed);
    }

    /// The process is stopping: the reader ends at its next read.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// True once [`Shared::stop`] was called.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Wheels stopped, stream paused, robot back to Passive, and every byte sent
    /// (`tcdrain`: the process may end next); false if the port is not open.
    pub fn stop_robot(&self) -> bool {
        self.write(oi::drive_direct(0, 0).as_slice())
            && self.write(oi::pause_resume(false).as_slice())
            && self.write(oi::start().as_slice())
            && self.with_port(|port| port.flush())
    }
}

/// Opens `path` at 115200 8N1 with no flow control and its input flushed.
pub fn open(path: &Path) -> anyhow::Result<TTYPort> {
    // A regular file or a directory would fail later with ENOTTY ("Not a typewriter").
    if let Ok(meta) = std::fs::metadata(path) {
        use std::os::unix::fs::FileTypeExt;
        if !meta.file_type().is_char_device() {
            anyhow::bail!(
                "{} is not a serial device (it is a {}); give the Create 2's port, e.g. /dev/ttyUSB0",
                path.display(),
                if meta.is_dir() {
                    "directory"
                } else {
                    "regular file or socket"
                }
            );
        }
    }
    let port = serialport::new(path.to_string_lossy(), reckon_ipc_types::constants::OI_BAUD)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::from_millis(100))
        .open_native()
        .with_context(|| format!("opening {}", path.display()))?;
    // serialport flushes on open only on macOS: stale bytes would otherwise look like frames.
    port.clear(ClearBuffer::Input).context("flushing input")?;
    Ok(port)
}

/// What [`PortWait::wait`] saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PortEvent {
    /// Bytes to read.
    Input,
    /// The line hung up or failed (the simulator closed its end, the USB adapter was pulled).
    Gone,
    /// Nothing within the timeout.
    Timeout,
}

/// The reader's wait for the robot's bytes: edge-triggered epoll on the port.
///
/// A tty's `poll` (and a `read` that finds the queue empty) first waits for the kernel worker
/// that moves received bytes into the queue to finish. The reader, at realtime priority, wakes
/// while that worker is still finishing the frame it delivered, and preempts it when they share
/// a core; polling again at once, it slept on the worker and was woken a second time: two
/// wake-ups per frame. An edge-triggered epoll does not poll the tty again before it sleeps, and
/// the reader reads only when told that bytes are there: one wake-up per frame.
pub struct PortWait {
    epoll: nix::sys::epoll::Epoll,
}

impl PortWait {
    /// Registers `port`'s input (edge-triggered) with a new epoll instance.
    pub fn new(port: &TTYPort) -> nix::Result<Self> {
        use nix::sys::epoll::{Epoll, EpollCreateFlags, EpollEvent, EpollFlags};
        let epoll = Epoll::new(EpollCreateFlags::EPOLL_CLOEXEC)?;
        epoll.add(
            borrow(port),
            EpollEvent::new(EpollFlags::EPOLLIN | EpollFlags::EPOLLET, 0),
        )?;
        Ok(Self { epoll })
    }

    /// Waits up to `timeout_ms` for bytes; a signal ends it early as a timeout.
    pub fn wait(&self, timeout_ms: u16) -> nix::Result<PortEvent> {
        use nix::sys::epoll::{EpollEvent, EpollFlags};
        let mut events = [EpollEvent::empty()];
        match self.epoll.wait(&mut events, timeout_ms) {
            Ok(0) | Err(nix::errno::Errno::EINTR) => Ok(PortEvent::Timeout),
            Ok(_) if events[0].events().contains(EpollFlags::EPOLLIN) => Ok(PortEvent::Input),
            Ok(_) => Ok(PortEvent::Gone),
            Err(errno) => Err(errno),
        }
    }
}

/// Reads what is in `port`'s input queue into `buffer` (at least one byte when
/// [`PortWait::wait`] said [`PortEvent::Input`]; the port is blocking and its VMIN is 1, so
/// call it only then). A hung-up line reads 0 or fails.
pub fn read_ready(port: &TTYPort, buffer: &mut [u8]) -> std::io::Result<usize> {
    nix::unistd::read(borrow(port), buffer).map_err(std::io::Error::from)
}

/// True when more bytes wait in `port`'s input queue (after a read that filled its buffer).
pub fn more_ready(port: &TTYPort) -> bool {
    use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
    let mut fds = [PollFd::new(borrow(port), PollFlags::POLLIN)];
    poll(&mut fds, PollTimeout::ZERO).is_ok_and(|ready| {
        ready == 1
            && fds[0]
                .revents()
                .is_some_and(|e| e.contains(PollFlags::POLLIN))
    })
}

fn borrow(port: &TTYPort) -> BorrowedFd<'_> {
    #[allow(unsafe_code)]
    // SAFETY: the descriptor is the port's own, open for as long as `port` is borrowed.
    unsafe {
        BorrowedFd::borrow_raw(port.as_raw_fd())
    }
}
