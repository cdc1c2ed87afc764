//! I2C transactions over a Unix stream socket: the simulator serves device registers on it,
//! and [`SimI2c`] is an embedded-hal `I2c` bus that talks to it.
//!
//! One transaction (everything between START and STOP, repeated starts included) is one
//! request and one response:
//!
//! ```text
//! request:  address u8 · operation count u8 · per operation: kind u8 (0 write, 1 read) · length u8 · written bytes
//! response: status u8 (see `reply`) · the bytes of every read, in order (only when status is OK)
//! ```

use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};
pub use reckon_hmc5883l::sim_wire::*;
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Encodes a request for `operations` into `out` (cleared first).
pub fn encode_request(
    address: u8,
    operations: &[Operation<'_>],
    out: &mut Vec<u8>,
) -> Result<(), SimBusError> {
    out.clear();
    if operations.len() > MAX_OPERATIONS {
        return Err(SimBusError::TooLong);
    }
    out.push(address);
    out.push(operations.len() as u8);
    for operation in operations {
        match operation {
            Operation::Write(data) => {
                let length = u8::try_from(data.len()).map_err(|_| SimBusError::TooLong)?;
                out.extend_from_slice(&[op::WRITE, length]);
                out.extend_from_slice(data);
            }
            Operation::Read(buffer) => {
                let length = u8::try_from(buffer.len()).map_err(|_| SimBusError::TooLong)?;
                out.extend_from_slice(&[op::READ, length]);
            }
        }
    }
    Ok(())
}

/// What can go wrong on the simulated bus.
#[derive(Debug, thiserror::Error)]
pub enum SimBusError {
    /// The socket is not there or refuses connections.
    #[error("simulated I2C bus {path}: cannot connect ({source}); is reckon-sim running?")]
    Connect {
        /// The socket.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The connection broke mid-transaction.
    #[error("simulated I2C bus: connection lost: {0}")]
    Io(#[from] std::io::Error),
    /// No device acknowledged the address.
    #[error("no device acknowledged address 0x{0:02X}")]
    NackAddress(u8),
    /// A data byte was not acknowledged.
    #[error("data byte not acknowledged")]
    NackData,
    /// A bus fault.
    #[error("bus error")]
    Bus,
    /// The simulator did not understand the request.
    #[error("the simulator rejected the request as malformed")]
    Malformed,
    /// More than 255 bytes or 8 operations.
    #[error("transaction too long for the simulated bus")]
    TooLong,
}

impl embedded_hal::i2c::Error for SimBusError {
    fn kind(&self) -> ErrorKind {
        match self {
            SimBusError::NackAddress(_) => ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address),
            SimBusError::NackData => ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data),
            SimBusError::Bus => ErrorKind::Bus,
            SimBusError::Connect { .. }
            | SimBusError::Io(_)
            | SimBusError::Malformed
            | SimBusError::TooLong => ErrorKind::Other,
        }
    }
}

/// An embedded-hal I2C bus served by the simulator over a Unix socket. Connects on first use
/// and again after the connection broke.
#[derive(Debug)]
pub struct SimI2c {
    path: PathBuf,
    stream: Option<UnixStream>,
    request: Vec<u8>,
    response: Vec<u8>,
}

/// How long one transaction may take before the bus counts as broken.
const TRANSACTION_TIMEOUT: Duration = Duration::from_millis(200);

impl SimI2c {
    /// A bus at socket `path` (not connected yet).
    pub fn new(path: impl AsRef<Path>) -> Self {
        Self {
            path: path.as_ref().to_path_buf(),
            stream: None,
            request: Vec::with_capacity(64),
            response: Vec::with_capacity(64),
        }
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn stream(&mut self) -> Result<&mut UnixStream, SimBusError> {
        if self.stream.is_none() {
            let stream =
                UnixStream::connect(&self.path).map_err(|source| SimBusError::Connect {
                    path: self.path.clone(),
                    source,
                })?;
            stream.set_read_timeout(Some(TRANSACTION_TIMEOUT))?;
            stream.set_write_timeout(Some(TRANSACTION_TIMEOUT))?;
            self.stream = Some(stream);
        }
        self.stream
            .as_mut()
            .ok_or_else(|| SimBusError::Io(std::io::ErrorKind::NotConnected.into()))
    }

    fn exchange(
        &mut self,
        address: u8,
        operations: &mut [Operation<'_>],
    ) -> Result<(), SimBusError> {
        encode_request(address, operations, &mut self.request)?;
        let read_total: usize = operations
            .iter()
            .map(|o| match o {
                Operation::Read(buffer) => buffer.len(),
                Operation::Write(_) => 0,
            })
            .sum();
        let request = std::mem::take(&mut self.request);
        let mut response = std::mem::take(&mut self.response);
        let result = (|| {
            let stream = self.stream()?;
            stream.write_all(&request)?;
            let mut status = [0u8; 1];
            stream.read_exact(&mut status)?;
            match status[0] {
                reply::OK => {}
                reply::NACK_ADDRESS => return Err(SimBusError::NackAddress(address)),
                reply::NACK_DATA => return Err(SimBusError::NackData),
                reply::BUS_ERROR => return Err(SimBusError::Bus),
                _ => return Err(SimBusError::Malformed),
            }
            response.resize(read_total, 0);
            stream.read_exact(&mut response)?;
            Ok(())
        })();
        self.request = request;
        if let Err(SimBusError::Io(_) | SimBusError::Connect { .. }) = &result {
            self.stream = None;
        }
        if result.is_ok() {
            let mut offset = 0;
            for operation in operations.iter_mut() {
                if let Operation::Read(buffer) = operation {
                    buffer.copy_from_slice(&response[offset..offset + buffer.len()]);
                    offset += buffer.len();
                }
            }
        }
        self.response = response;
        result
    }
}

impl ErrorType for SimI2c {
    type Error = SimBusError;
}

impl I2c for SimI2c {
    fn transaction(
        &mut self,
        address: u8,
        operations: &mut [Operation<'_>],
    ) -> Result<(), Self::Error> {
        self.exchange(address, operations)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_round_trips() {
        let mut buffer = [0u8; 6];
        let mut out = Vec::new();
        encode_request(
            0x1E,
            &[Operation::Write(&[0x03]), Operation::Read(&mut buffer)],
            &mut out,
        )
        .unwrap();
        assert_eq!(out, [0x1E, 2, op::WRITE, 1, 0x03, op::READ, 6]);
        let (address, operations) = read_request(&mut out.as_slice()).unwrap().unwrap();
        assert_eq!(address, 0x1E);
        assert_eq!(operations, [Request::Write(vec![0x03]), Request::Read(6)]);
        assert!(read_request(&mut [].as_slice()).unwrap().is_none());
        assert!(read_request(&mut [0x1E, 1, 9, 0].as_slice()).is_err());
    }
}
