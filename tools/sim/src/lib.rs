//! # reckon-sim
//!
//! The simulated Create 2's pure parts, also used by the offline accuracy benchmark:
//! [`world`] (physics and noise), [`robot`] (the Open Interface state machine), [`compass`]
//! (the HMC5883L and the magnetic field), [`link`] (the serial link's faults), [`rng`]; and the
//! binary's I/O shell around them: [`cli`], [`pty`], [`i2c`], [`serve`].

pub mod cli;
pub mod compass;
pub mod i2c;
pub mod link;
pub mod pty;
pub mod rng;
pub mod robot;
pub mod serve;
pub mod world;
