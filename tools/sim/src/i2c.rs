//! Serves the simulated I2C bus on a Unix socket: one thread per client, one locked
//! transaction per request (see `reckon_hmc5883l::sim_wire` for the framing).

use crate::compass::Magnetometer;
use anyhow::Context;
use reckon_hmc5883l::sim_wire::{read_request, reply};
use std::io::Write;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The socket, removed again when dropped.
#[derive(Debug)]
pub struct I2cServer {
    path: PathBuf,
}

impl I2cServer {
    /// Binds `path` (replacing a stale socket) and serves `device` on it from a thread.
    pub fn start(path: &Path, device: Arc<Mutex<Magnetometer>>) -> anyhow::Result<Self> {
        if path.exists() {
            std::fs::remove_file(path)
                .with_context(|| format!("removing the stale socket {}", path.display()))?;
        }
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let listener = UnixListener::bind(path)
            .with_context(|| format!("binding the I2C socket {}", path.display()))?;
        std::thread::Builder::new()
            .name("i2c-accept".into())
            .spawn(move || {
                for stream in listener.incoming() {
                    match stream {
                        Ok(stream) => {
                            let device = Arc::clone(&device);
                            let spawned = std::thread::Builder::new()
                                .name("i2c-client".into())
                                .spawn(move || serve(stream, &device));
                            if let Err(error) = spawned {
                                tracing::warn!("cannot serve an I2C client: {error}");
                            }
                        }
                        Err(error) => tracing::warn!("I2C socket accept failed: {error}"),
                    }
                }
            })
            .context("spawning the I2C server thread")?;
        Ok(Self {
            path: path.to_path_buf(),
        })
    }
}

impl Drop for I2cServer {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn serve(mut stream: UnixStream, device: &Mutex<Magnetometer>) {
    tracing::info!("I2C client connected");
    let mut response = Vec::with_capacity(64);
    loop {
        let (address, operations) = match read_request(&mut stream) {
            Ok(Some(request)) => request,
            Ok(None) => break,
            Err(error) => {
                tracing::warn!("malformed I2C request: {error}");
                let _ = stream.write_all(&[reply::MALFORMED]);
                break;
            }
        };
        response.clear();
        response.push(reply::OK);
        let status = match device.lock() {
            Ok(mut device) => device.transaction(
                address,
                &operations,
                reckon_kit::monotonic_ns(),
                &mut response,
            ),
            Err(_) => reply::BUS_ERROR,
        };
        let written = if status == reply::OK {
            stream.write_all(&response)
        } else {
            stream.write_all(&[status])
        };
        if written.is_err() {
            break;
        }
    }
    tracing::info!("I2C client disconnected");
}
