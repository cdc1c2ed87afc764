//! I2C transactions over a Unix stream socket: the simulator serves device registers on it,
//! and the compass driver's `SimI2c` is an embedded-hal `I2c` bus that talks to it. This is
//! the framing both ends share; the device side parses requests with [`read_request`].
//!
//! One transaction (everything between START and STOP, repeated starts included) is one
//! request and one response:
//!
//! ```text
//! request:  address u8 · operation count u8 · per operation: kind u8 (0 write, 1 read) · length u8 · written bytes
//! response: status u8 (see `reply`) · the bytes of every read, in order (only when status is OK)
//! ```

use std::io::Read;

/// Response status bytes.
pub mod reply {
    /// The transaction was carried out.
    pub const OK: u8 = 0;
    /// No device acknowledged its address.
    pub const NACK_ADDRESS: u8 = 1;
    /// The device refused a data byte.
    pub const NACK_DATA: u8 = 2;
    /// The bus failed (e.g. an injected fault).
    pub const BUS_ERROR: u8 = 3;
    /// The request could not be parsed.
    pub const MALFORMED: u8 = 4;
}

/// Operation kinds.
pub mod op {
    /// Master writes.
    pub const WRITE: u8 = 0;
    /// Master reads.
    pub const READ: u8 = 1;
}

/// Largest number of operations in one transaction.
pub const MAX_OPERATIONS: usize = 8;

/// One operation of a parsed request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// Write these bytes.
    Write(Vec<u8>),
    /// Read this many bytes.
    Read(usize),
}

/// Reads one request from `stream`: the address and its operations. `Ok(None)` on a clean end
/// of stream before a request.
pub fn read_request(stream: &mut impl Read) -> std::io::Result<Option<(u8, Vec<Request>)>> {
    let mut head = [0u8; 2];
    match stream.read_exact(&mut head) {
        Ok(()) => {}
        Err(error) if error.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(error) => return Err(error),
    }
    let [address, count] = head;
    if usize::from(count) > MAX_OPERATIONS {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{count} operations in one transaction; at most {MAX_OPERATIONS}"),
        ));
    }
    let mut operations = Vec::with_capacity(usize::from(count));
    for _ in 0..count {
        let mut op_head = [0u8; 2];
        stream.read_exact(&mut op_head)?;
        let length = usize::from(op_head[1]);
        match op_head[0] {
            op::WRITE => {
                let mut data = vec![0u8; length];
                stream.read_exact(&mut data)?;
                operations.push(Request::Write(data));
            }
            op::READ => operations.push(Request::Read(length)),
            other => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("unknown operation kind {other}"),
                ));
            }
        }
    }
    Ok(Some((address, operations)))
}
