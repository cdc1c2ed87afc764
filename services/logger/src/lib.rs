//! # reckon-logger
//!
//! - [`cdr`]: CDR encoding of the Foxglove views (PoseInFrame, FrameTransform, Log, HeadingError);
//! - [`files`]: crash-safe MCAP files, salvage, `reckon log info`;
//! - [`recorder`]: samples in, files out (skip, gaps, rotation, flush);
//! - [`service`]: the I/O shell (salvage at start, metadata, the drain loop);
//! - [`truth`]: the estimates' errors against the simulator's truth (`/odometry/heading_error`).

pub mod cdr;
pub mod files;
pub mod recorder;
pub mod service;
pub mod truth;
