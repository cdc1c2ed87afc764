//! # reckon-sim
//!
//! The simulated Create 2's pure parts, also used by the offline accuracy benchmark:
//! [`world`] (physics and noise), [`robot`] (the Open Interface state machine), [`compass`]
//! (the HMC5883L and the magnetic field), [`rng`].

pub mod compass;
pub mod rng;
pub mod robot;
pub mod world;
