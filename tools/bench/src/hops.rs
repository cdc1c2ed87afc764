//! One hop of the comparison pipelines, over any of the three transports: a process receives
//! on hop `n` and sends on hop `m`. The relays forward hop `n` to `n + 1`; the source sends
//! hop 1 and receives hop 3. A message carries its loop index in its first 8 bytes (an
//! iceoryx2 event carries nothing: a wake-up).

use crate::pipeline::Transport;
use iceoryx2::prelude::*;
use reckon_kit::Prefix;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What a receive brought.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Got {
    /// A message with this loop index.
    Index(u64),
    /// A wake-up without payload (an event).
    Wake,
    /// Nothing within the timeout.
    Nothing,
}

/// The receiving end of a hop.
pub trait Inbox {
    /// Waits up to `timeout` for the next message.
    fn recv(&mut self, timeout: Duration) -> anyhow::Result<Got>;
}

/// The sending end of a hop.
pub trait Outbox {
    /// Sends the message of loop `index`.
    fn send(&mut self, index: u64) -> anyhow::Result<()>;
}

/// Where a process sits in the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Position {
    /// The source and sink: sends hop 1, receives hop 3.
    Source,
    /// Relay `n` (1 or 2): receives hop `n`, sends hop `n + 1`.
    Relay(usize),
}

impl Position {
    fn hops(self) -> (usize, usize) {
        match self {
            Position::Source => (3, 1),
            Position::Relay(hop) => (hop, hop + 1),
        }
    }

    /// The Zenoh port offset it listens on, and those it connects to.
    fn zenoh_ports(self) -> (u16, Vec<u16>) {
        match self {
            Position::Source => (0, Vec::new()),
            Position::Relay(hop) => (hop as u16, (0..hop as u16).collect()),
        }
    }
}

/// Both ends of one process, and what keeps them open.
pub struct Ends {
    /// Where it receives.
    pub inbox: Box<dyn Inbox>,
    /// Where it sends.
    pub outbox: Box<dyn Outbox>,
}

/// The ends of `position` over `transport` in the run named `run` (a directory for sockets,
/// an iceoryx2 prefix or a Zenoh key root), sending messages of `size` bytes; Zenoh listens
/// on `port` + its offset.
pub fn open(
    transport: Transport,
    run: &str,
    port: u16,
    position: Position,
    size: usize,
) -> anyhow::Result<Ends> {
    let (receive_on, send_on) = position.hops();
    Ok(match transport {
        Transport::Uds => {
            let input = uds_path(run, receive_on);
            let _ = std::fs::remove_file(&input);
            let socket = UnixDatagram::bind(&input)?;
            let output = socket.try_clone()?;
            Ends {
                inbox: Box::new(UdsInbox {
                    socket,
                    buffer: vec![0; 4096],
                }),
                outbox: Box::new(UdsOutbox {
                    socket: output,
                    to: uds_path(run, send_on),
                    message: vec![0; size.max(8)],
                }),
            }
        }
        Transport::Event => {
            let node = NodeBuilder::new()
                .config(&prefixed_config(run)?)
                .create::<ipc::Service>()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let listener = event(&node, receive_on)?
                .listener_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let notifier = event(&node, send_on)?
                .notifier_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            Ends {
                inbox: Box::new(EventInbox { listener }),
                outbox: Box::new(EventOutbox {
                    notifier,
                    _node: node,
                }),
            }
        }
        Transport::Zenoh => {
            use zenoh::Wait;
            let (listen, connect) = position.zenoh_ports();
            let session = zenoh_session(port, listen, &connect)?;
            let subscriber = session
                .declare_subscriber(format!("{run}/hop{receive_on}"))
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let publisher = session
                .declare_publisher(format!("{run}/hop{send_on}"))
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            Ends {
                inbox: Box::new(ZenohInbox { subscriber }),
                outbox: Box::new(ZenohOutbox {
                    publisher,
                    message: vec![0; size.max(8)],
                    _session: session,
                }),
            }
        }
    })
}

impl Ends {
    /// Sends until something comes back (every process of the pipeline is up and, for Zenoh,
    /// the routes exist), then drains what is left over.
    pub fn wait_until_connected(&mut self, within: Duration) -> anyhow::Result<()> {
        let start = std::time::Instant::now();
        loop {
            anyhow::ensure!(
                start.elapsed() < within,
                "the relays did not connect within {within:?}"
            );
            self.outbox.send(u64::MAX)?;
            if self.inbox.recv(Duration::from_millis(200))? != Got::Nothing {
                break;
            }
        }
        while self.inbox.recv(Duration::from_millis(100))? != Got::Nothing {}
        Ok(())
    }
}

fn uds_path(run: &str, hop: usize) -> PathBuf {
    Path::new(run).join(format!("hop{hop}.sock"))
}

struct UdsInbox {
    socket: UnixDatagram,
    buffer: Vec<u8>,
}

impl Inbox for UdsInbox {
    fn recv(&mut self, timeout: Duration) -> anyhow::Result<Got> {
        self.socket
            .set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        match self.socket.recv(&mut self.buffer) {
            Ok(n) if n >= 8 => Ok(Got::Index(index_of(&self.buffer))),
            Ok(_) => Ok(Got::Nothing),
            Err(error)
                if matches!(
                    error.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Ok(Got::Nothing)
            }
            Err(error) => Err(error.into()),
        }
    }
}

struct UdsOutbox {
    socket: UnixDatagram,
    to: PathBuf,
    message: Vec<u8>,
}

impl Outbox for UdsOutbox {
    fn send(&mut self, index: u64) -> anyhow::Result<()> {
        self.message[..8].copy_from_slice(&index.to_le_bytes());
        // The next process may not be up yet at the very start: that message is lost.
        let _ = self.socket.send_to(&self.message, &self.to);
        Ok(())
    }
}

struct EventInbox {
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
}

impl Inbox for EventInbox {
    fn recv(&mut self, timeout: Duration) -> anyhow::Result<Got> {
        let notifications = self
            .listener
            .timed_wait(|_| {}, timeout)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        Ok(if notifications > 0 {
            Got::Wake
        } else {
            Got::Nothing
        })
    }
}

struct EventOutbox {
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    _node: Node<ipc::Service>,
}

impl Outbox for EventOutbox {
    fn send(&mut self, _index: u64) -> anyhow::Result<()> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("{e:?}"))
    }
}

struct ZenohInbox {
    subscriber:
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

impl Inbox for ZenohInbox {
    fn recv(&mut self, timeout: Duration) -> anyhow::Result<Got> {
        match self.subscriber.recv_timeout(timeout) {
            Ok(Some(sample)) => {
                let bytes = sample.payload().to_bytes();
                Ok(if bytes.len() >= 8 {
                    Got::Index(index_of(&bytes))
                } else {
                    Got::Nothing
                })
            }
            Ok(None) => Ok(Got::Nothing),
            Err(error) => anyhow::bail!("receiving: {error}"),
        }
    }
}

struct ZenohOutbox {
    publisher: zenoh::pubsub::Publisher<'static>,
    message: Vec<u8>,
    _session: zenoh::Session,
}

impl Outbox for ZenohOutbox {
    fn send(&mut self, index: u64) -> anyhow::Result<()> {
        use zenoh::Wait;
        self.message[..8].copy_from_slice(&index.to_le_bytes());
        self.publisher
            .put(self.message.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
    }
}

fn index_of(bytes: &[u8]) -> u64 {
    let mut index = [0u8; 8];
    index.copy_from_slice(&bytes[..8]);
    u64::from_le_bytes(index)
}

fn prefixed_config(prefix: &str) -> anyhow::Result<iceoryx2::config::Config> {
    let prefix = Prefix::new(prefix)?;
    prefix.ensure_runtime_dir()?;
    prefix.iceoryx2_config()
}

fn event(
    node: &Node<ipc::Service>,
    hop: usize,
) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    node.service_builder(
        &ServiceName::new(&format!("bench/floor/hop{hop}"))
            .map_err(|e| anyhow::anyhow!("{e:?}"))?,
    )
    .event()
    .open_or_create()
    .map_err(|e| anyhow::anyhow!("{e:?}"))
}

/// A peer on loopback (no multicast, no TLS), listening on `port + listen`, connecting to the
/// others.
fn zenoh_session(port: u16, listen: u16, connect: &[u16]) -> anyhow::Result<zenoh::Session> {
    reckon_bridge::session::open(&reckon_bridge::session::SessionOptions {
        connect: connect
            .iter()
            .map(|c| format!("tcp/127.0.0.1:{}", port + c))
            .collect(),
        listen: vec![format!("tcp/127.0.0.1:{}", port + listen)],
        multicast: false,
        zenoh_config: None,
        // A transport comparison on loopback: plain TCP, like the other relays.
        security: reckon_bridge::session::Security::Insecure,
    })
}
