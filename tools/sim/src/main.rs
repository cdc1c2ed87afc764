//! `reckon-sim`: a simulated iRobot Create 2 on a pseudo-terminal.
//!
//! It serves the Open Interface (the same bytes a real robot sends and takes) on a pty whose
//! stable path it prints, runs the differential-drive physics with seeded noise models, can
//! inject link and encoder faults, and publishes ground truth on `sim/truth`. It also serves a
//! simulated HMC5883L compass on an I2C bus over a Unix socket, measuring the true yaw. The
//! loop is [`reckon_sim::serve`]; this is its entry point.

use reckon_sim::cli::SimArgs;

fn main() {
    reckon_kit::service::main(|args: SimArgs| reckon_sim::serve::run(&args));
}
