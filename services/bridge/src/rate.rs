//! Rate limits of the bridge: the kit's token bucket and downsampling rule (shared with the
//! Foxglove server). A downsampled topic is paced by a `Waiter` timer at its limit.

pub use reckon_kit::rate::{RateLimit, downsampled};
