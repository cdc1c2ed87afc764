//! The simulator's end of a pseudo-terminal: raw mode, a stable symlink, a non-blocking
//! master, and hang-up detection (no client has the port open).

use anyhow::Context;
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};

/// An open pty whose slave is reachable at `link`.
#[derive(Debug)]
pub struct Pty {
    master: OwnedFd,
    /// The slave device, e.g. `/dev/pts/4`.
    pub slave_path: PathBuf,
    /// The stable symlink clients open.
    pub link: PathBuf,
}

/// What a poll of the master found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Readiness {
    /// A client has the port open and sent bytes.
    Readable,
    /// A client has the port open, nothing to read.
    Idle,
    /// No client has the port open.
    NoClient,
}

impl Pty {
    /// Opens a pty in raw mode and points `link` at its slave.
    pub fn open(link: &Path) -> anyhow::Result<Self> {
        let pair = openpty(None, None).context("openpty")?;
        // Raw mode: no XON/XOFF (0x13 is the stream header), no echo, no CR/LF mapping.
        let mut termios = tcgetattr(&pair.slave).context("tcgetattr")?;
        cfmakeraw(&mut termios);
        tcsetattr(&pair.slave, SetArg::TCSANOW, &termios).context("tcsetattr")?;
        let slave_path = nix::unistd::ttyname(&pair.slave).context("ttyname")?;
        let flags = fcntl(&pair.master, FcntlArg::F_GETFL).context("F_GETFL")?;
        fcntl(
            &pair.master,
            FcntlArg::F_SETFL(OFlag::from_bits_truncate(flags) | OFlag::O_NONBLOCK),
        )
        .context("F_SETFL")?;
        if let Some(parent) = link.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let _ = std::fs::remove_file(link);
        std::os::unix::fs::symlink(&slave_path, link)
            .with_context(|| format!("linking {} -> {}", link.display(), slave_path.display()))?;
        // The slave is closed here: while no client holds it, the master reports a hang-up,
        // and the simulator stops streaming into a port nobody reads.
        drop(pair.slave);
        Ok(Self {
            master: pair.master,
            slave_path,
            link: link.to_path_buf(),
        })
    }

    /// Waits up to `timeout_ms` for bytes from a client. Returns at once with `NoClient` when
    /// nobody has the port open (the caller sleeps instead of spinning).
    pub fn wait(&self, timeout_ms: u16) -> Readiness {
        let mut fds = [PollFd::new(self.master.as_fd(), PollFlags::POLLIN)];
        match poll(&mut fds, PollTimeout::from(timeout_ms)) {
            Ok(0) => Readiness::Idle,
            Ok(_) => {
                let revents = fds[0].revents().unwrap_or(PollFlags::empty());
                if revents.contains(PollFlags::POLLIN) {
                    Readiness::Readable
                } else if revents.intersects(PollFlags::POLLHUP | PollFlags::POLLERR) {
                    Readiness::NoClient
                } else {
                    Readiness::Idle
                }
            }
            Err(_) => Readiness::Idle,
        }
    }

    /// Reads what is there (non-blocking); an empty result when nothing is.
    pub fn read(&self, buffer: &mut [u8]) -> usize {
        nix::unistd::read(&self.master, buffer).unwrap_or(0)
    }

    /// Writes `bytes`; returns how many the pty took (output is dropped when its buffer is
    /// full, as a real UART would lose it).
    pub fn write(&self, bytes: &[u8]) -> usize {
        nix::unistd::write(&self.master, bytes).unwrap_or(0)
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        // Only remove the link if it still points at this pty.
        if std::fs::read_link(&self.link).is_ok_and(|target| target == self.slave_path) {
            let _ = std::fs::remove_file(&self.link);
        }
    }
}
