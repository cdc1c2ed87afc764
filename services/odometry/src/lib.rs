//! # reckon-odometry
//!
//! The estimator's pure core: [`glitch`] (encoder gates), [`kinematics`] (corrected dead
//! reckoning), [`ekf`] (compass fusion), [`estimator`] (the three together, checkpoints),
//! [`checkpoint_file`] (the two-slot mapped checkpoint file),
//! [`replay`] (recorded inputs through the estimator, compared bit for bit), [`umbmark`] (the
//! calibration of the systematic errors from UMBmark squares); [`service`], the loop that wires
//! it to iceoryx2 (`main.rs` starts it).

pub mod checkpoint_file;
pub mod ekf;
pub mod estimator;
pub mod glitch;
pub mod kinematics;
pub mod replay;
pub mod service;
pub mod umbmark;
