//! The serial port and what the driver's two threads share around it (I/O).

use anyhow::Context;
use reckon_ipc_types::link_state;
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::io::Write;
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
