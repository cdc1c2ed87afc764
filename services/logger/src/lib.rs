//! # reckon-logger
//!
//! - [`cdr`]: CDR encoding of the Foxglove views (PoseInFrame, FrameTransform, Log);
//! - [`files`]: crash-safe MCAP files, salvage, `reckon log info`;
//! - [`recorder`]: samples in, files out (skip, gaps, rotation, flush).

pub mod cdr;
pub mod files;
pub mod recorder;
