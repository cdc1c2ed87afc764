//! Serial benchmarks: decoder throughput, and the driver's latency from the last byte of a
//! frame on the pty to the published sample.

use crate::stats::summarise;
use anyhow::Context;
use iceoryx2::prelude::*;
use nix::pty::openpty;
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use reckon_ipc_types::{Create2Sensors, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicSubscriber, monotonic_ns};
use reckon_serial_driver::oi::{self, DRIVER_STREAM_IDS, PacketValues, StreamDecoder};
use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

/// The driver's stream frame with these encoder counts (a full battery, safe mode).
pub fn stream_frame(left_counts: u16, right_counts: u16) -> Vec<u8> {
    let mut values = PacketValues::default();
    for id in 7..=58u8 {
        values.set(id, 0);
    }
    values.set(43, i32::from(left_counts));
    values.set(44, i32::from(right_counts));
    values.set(22, 16000);
    values.set(35, 2); // OI mode: safe
    let mut out = [0u8; 200];
    let len = oi::encode_stream_frame(DRIVER_STREAM_IDS, &values, &mut out);
    out[..len].to_vec()
}

/// A frame carrying `index` in its encoder counts (low 16 bits left, high right).
fn frame_bytes(index: u32) -> Vec<u8> {
    stream_frame((index & 0xFFFF) as u16, (index >> 16) as u16)
}

/// A raw pty for this process to play the robot on: its master, and the slave's path for the
/// driver.
pub fn robot_pty() -> anyhow::Result<(nix::pty::OpenptyResult, std::path::PathBuf)> {
    let pair = openpty(None, None)?;
    let mut termios = tcgetattr(&pair.slave)?;
    cfmakeraw(&mut termios);
    tcsetattr(&pair.slave, SetArg::TCSANOW, &termios)?;
    let slave_path = nix::unistd::ttyname(&pair.slave)?;
    Ok((pair, slave_path))
}

/// Frames per second the decoder sustains on clean input and with 1 garbage byte in 50.
pub fn decoder_throughput() -> String {
    let mut clean = Vec::new();
    let mut dirty = Vec::new();
    for index in 0..10_000u32 {
        let frame = frame_bytes(index);
        clean.extend_from_slice(&frame);
        dirty.extend_from_slice(&frame);
        // Garbage between frames that looks like a header: 0x13 and a plausible length.
        dirty.extend_from_slice(&[19, 56, 0x2B]);
    }
    let mut lines = vec![
        "| input | frames decoded | bytes/frame | frames/s | MB/s |".to_string(),
        "|---|---|---|---|---|".to_string(),
    ];
    for (name, bytes) in [
        ("clean stream", &clean),
        ("3 header-like garbage bytes after every frame", &dirty),
    ] {
        let mut frames = 0u64;
        let start = Instant::now();
        let mut rounds = 0;
        while start.elapsed() < Duration::from_secs(2) {
            let mut decoder = StreamDecoder::expecting(DRIVER_STREAM_IDS);
            for chunk in bytes.chunks(64) {
                decoder.push(black_box(chunk), |v| {
                    black_box(v);
                });
            }
            frames += decoder.stats().good_frames;
            rounds += 1;
        }
        let seconds = start.elapsed().as_secs_f64();
        let per_frame = bytes.len() as f64 / 10_000.0;
        lines.push(format!(
            "| {name} | {frames} | {per_frame:.1} | {:.0} | {:.1} |",
            frames as f64 / seconds,
            (bytes.len() * rounds) as f64 / seconds / 1e6
        ));
    }
    lines.join("\n")
}

/// The driver process against a pty this benchmark plays the robot on: each frame's last byte
/// is written at a recorded time; the sample on `create2/sensors` carries the frame's index in
/// its encoder counts.
pub fn driver_latency(bin_dir: &Path, frames: u32) -> anyhow::Result<String> {
    let prefix_text = format!("bench{}_", std::process::id());
    let prefix = Prefix::new(&prefix_text)?;
    let (pair, slave_path) = robot_pty()?;
    let node = IpcNode::new(&prefix, "bench")?;
    let sensors = TopicSubscriber::<Create2Sensors>::new(
        &node,
        registry::CREATE2_SENSORS,
        SubscriberOptions {
            buffer_size: 64,
            history: 0,
        },
    )?;
    let mut child = std::process::Command::new(bin_dir.join("reckon-serial-driver"))
        .args(["--port", &slave_path.to_string_lossy()])
        .env("RECKON_PREFIX", &prefix_text)
        .env("RUST_LOG", "warn")
        .spawn()
        .context("starting reckon-serial-driver (build it first)")?;
    std::thread::sleep(Duration::from_millis(500));
    // Drain what the driver wrote (Start, Safe, Stream) so the pty does not fill.
    let mut sink = [0u8; 4096];
    let flags = nix::fcntl::fcntl(&pair.master, nix::fcntl::FcntlArg::F_GETFL)?;
    nix::fcntl::fcntl(
        &pair.master,
        nix::fcntl::FcntlArg::F_SETFL(
            nix::fcntl::OFlag::from_bits_truncate(flags) | nix::fcntl::OFlag::O_NONBLOCK,
        ),
    )?;
    let waitset = reckon_kit::node::waitset()?;
    let guard = waitset
        .attach_deadline(sensors.listener(), Duration::from_millis(200))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut published_us = Vec::new();
    let mut received_us = Vec::new();
    let mut sent_at = vec![0u64; frames as usize];
    for index in 0..frames {
        let _ = nix::unistd::read(&pair.master, &mut sink);
        let bytes = frame_bytes(index + 1);
        let (head, last) = bytes.split_at(bytes.len() - 1);
        nix::unistd::write(&pair.master, head)?;
        std::thread::sleep(Duration::from_micros(300));
        sent_at[index as usize] = monotonic_ns();
        nix::unistd::write(&pair.master, last)?;
        let mut got = false;
        while !got {
            let mut timed_out = false;
            waitset
                .wait_and_process_once(|id| {
                    if id.has_missed_deadline(&guard) {
                        timed_out = true;
                    }
                    let received = monotonic_ns();
                    let _ = sensors.drain(|s| {
                        let frame = (u32::from(s.right_encoder_counts) << 16)
                            | u32::from(s.left_encoder_counts);
                        if frame == index + 1 {
                            let sent = sent_at[index as usize];
                            published_us
                                .push(s.header.published_ns.saturating_sub(sent) as f64 / 1e3);
                            received_us.push(received.saturating_sub(sent) as f64 / 1e3);
                            got = true;
                        }
                    });
                    CallbackProgression::Continue
                })
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            if timed_out && !got {
                break;
            }
        }
        // The real robot sends a frame every 15 ms; 5 ms keeps the run short.
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    drop(node);
    reckon_kit::node::remove_prefix_files(&prefix_text);
    let lost = frames as usize - published_us.len();
    let published = summarise(&mut published_us);
    let received = summarise(&mut received_us);
    Ok(format!(
        "| measured from the frame's last byte written to the pty | n | median | p99 | p99.9 | max |\n|---|---|---|---|---|---|\n{}\n{}\n\nFrames lost: {lost} of {frames}.",
        published.row("to `published_ns` of the sample (driver)", "µs"),
        received.row(
            "to a subscriber's WaitSet wake-up (driver + iceoryx2 hop)",
            "µs"
        ),
    ))
}
