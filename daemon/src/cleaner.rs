//! iceoryx2's dead-node cleanup on a thread of its own: it can block (a damaged management
//! segment, a node being cleaned by another process), and the supervisor loop must never wait
//! on it. The supervisor asks with a ticket; the thread answers over a datagram socket the
//! WaitSet watches.

use iceoryx2::node::NodeState;
use iceoryx2::prelude::*;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::sync::mpsc::{Sender, channel};
use std::time::Duration;

/// Asks the cleanup thread for a pass.
pub struct CleanupRequests(Sender<u64>);

/// The cleanup thread's answers, for the WaitSet.
#[derive(Debug)]
pub struct CleanupAnswers {
    answers: UnixDatagram,
    descriptor: FileDescriptor,
}

/// Starts the cleanup thread for the nodes of `config` (the daemon's prefix).
pub fn start(
    config: iceoryx2::config::Config,
) -> anyhow::Result<(CleanupRequests, CleanupAnswers)> {
    {
        let (answers, answer_tx) = UnixDatagram::pair()?;
        answers.set_nonblocking(true)?;
        let (requests, request_rx) = channel::<u64>();
        std::thread::Builder::new()
            .name("dead-node-cleanup".into())
            .spawn(move || {
                while let Ok(mut ticket) = request_rx.recv() {
                    // Requests that queued up while cleaning are served by one pass.
                    while let Ok(later) = request_rx.try_recv() {
                        ticket = ticket.max(later);
                    }
                    let (cleaned, failed) = cleanup_dead_nodes(&config);
                    if cleaned + failed > 0 {
                        tracing::debug!("dead nodes: {cleaned} cleaned, {failed} not");
                    }
                    if answer_tx.send(&ticket.to_le_bytes()).is_err() {
                        break;
                    }
                }
            })?;
        let descriptor = crate::process::non_owning_descriptor(answers.as_raw_fd())?;
        Ok((
            CleanupRequests(requests),
            CleanupAnswers {
                answers,
                descriptor,
            },
        ))
    }
}

impl CleanupRequests {
    /// Asks for a cleanup; answered by a ticket at least this large from
    /// [`CleanupAnswers::done`].
    pub fn request(&self, ticket: u64) {
        if self.0.send(ticket).is_err() {
            tracing::warn!("the dead-node cleanup thread is gone");
        }
    }
}

impl CleanupAnswers {
    /// The largest ticket served since the last call, if any.
    pub fn done(&self) -> Option<u64> {
        let mut served = None;
        let mut buffer = [0u8; 8];
        while let Ok(8) = self.answers.recv(&mut buffer) {
            served = Some(u64::from_le_bytes(buffer).max(served.unwrap_or(0)));
        }
        served
    }
}

impl FileDescriptorBased for CleanupAnswers {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.descriptor
    }
}
impl SynchronousMultiplexing for CleanupAnswers {}

/// Removes the resources of every dead node of `config`; returns (cleaned, failed).
pub fn cleanup_dead_nodes(config: &iceoryx2::config::Config) -> (u32, u32) {
    let (mut cleaned, mut failed) = (0, 0);
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(dead) = state {
            match dead.blocking_remove_stale_resources(Duration::ZERO) {
                Ok(_) => cleaned += 1,
                Err(_) => failed += 1,
            }
        }
        CallbackProgression::Continue
    });
    (cleaned, failed)
}
